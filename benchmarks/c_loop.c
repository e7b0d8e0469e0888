/* Q-greedyUCB's simulation loop as plain C: the yardstick for the compiled loop's speed.
 *
 * The same algorithm, step for step, as qgreedyucb.learn.kernel.make_advance inlining
 * qgreedyucb.learn.qgreedyucb.kernels(PLAIN) with the paper's settings (target "q",
 * random ties, epsilon 0, reference state 0) and the shadow optimal policy of the coupled
 * regret with a shared outcome law; the same xoshiro256** streams, so the same seed gives the
 * same numbers (benchmarks/c_loop.py checks it). Built by benchmarks/c_loop.py with
 * `cc -O2 -shared -fPIC`.
 */
#include <math.h>
#include <stdint.h>

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static inline uint64_t next_u64(uint64_t *s) {
    uint64_t result = rotl(s[1] * 5, 7) * 9;
    uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

static inline double uniform(uint64_t *s) {
    return (double)(next_u64(s) >> 11) * (1.0 / 9007199254740992.0);
}

static inline double max_valid(const double *T, long x, const long *valid, const long *n_valid,
                               long A) {
    double best = T[x * A + valid[x * A]];
    for (long j = 1; j < n_valid[x]; j++) {
        double v = T[x * A + valid[x * A + j]];
        if (v > best) best = v;
    }
    return best;
}

static inline long argmax_random(const double *T, long x, const long *valid,
                                 const long *n_valid, long A, uint64_t *rng) {
    long n = n_valid[x];
    double best = T[x * A + valid[x * A]];
    long arg = valid[x * A];
    long count = 1;
    for (long j = 1; j < n; j++) {
        double v = T[x * A + valid[x * A + j]];
        if (v > best) {
            best = v;
            arg = valid[x * A + j];
            count = 1;
        } else if (v == best) {
            count++;
        }
    }
    if (count > 1) {
        long pick = (long)(uniform(rng) * count);
        for (long j = 0; j < n; j++) {
            if (T[x * A + valid[x * A + j]] == best) {
                if (pick == 0) {
                    arg = valid[x * A + j];
                    break;
                }
                pick--;
            }
        }
    }
    return arg;
}

/* Runs `steps` slots from slot t in state *s (shadow in *s_shadow); returns the reward sum,
 * the shadow's in *shadow_total. Arrays as in TabularMDP: (S, A, K) successors,
 * probabilities, rewards; (S, A) valid lists; (S, A) Q, Qhat, counts; shadow rows (S, K). */
double advance(long steps, long t, long *s_io, long *s_shadow_io, const long *next_state,
               const double *next_prob, const double *next_reward, const long *valid,
               const long *n_valid, const long *shadow_next, const double *shadow_reward,
               double *Q, double *Qhat, long *counts, long S, long A, long K, double sigma,
               double delta, double phi, double theta, uint64_t *agent_rng,
               uint64_t *env_rng, double *shadow_total) {
    long s = *s_io, s_shadow = *s_shadow_io;
    double total = 0.0, shadow = 0.0;
    double SA = (double)S * (double)A;
    for (long i = 0; i < steps; i++) {
        t++;
        long a = argmax_random(Qhat, s, valid, n_valid, A, agent_rng);
        double u = uniform(env_rng);
        const double *p = next_prob + (s * A + a) * K;
        long k = 0;
        double acc = p[0];
        while (u >= acc && k < K - 1 && p[k + 1] > 0.0) {
            k++;
            acc += p[k];
        }
        long s_next = next_state[(s * A + a) * K + k];
        double r = next_reward[(s * A + a) * K + k];
        long idx = s * A + a;
        counts[idx]++;
        double kk = (double)counts[idx];
        double offset = max_valid(Q, 0, valid, n_valid, A);
        double future = max_valid(Q, s_next, valid, n_valid, A);
        double bonus = sigma * sqrt(log(SA * kk * (double)t / delta) / kk);
        double gamma = phi / (kk + theta);
        Q[idx] = (1.0 - gamma) * Q[idx] + gamma * (r + future - offset + bonus);
        if (Q[idx] < Qhat[idx]) Qhat[idx] = Q[idx];
        total += r;
        s = s_next;
        shadow += shadow_reward[s_shadow * K + k];
        s_shadow = shadow_next[s_shadow * K + k];
    }
    *s_io = s;
    *s_shadow_io = s_shadow;
    *shadow_total = shadow;
    return total;
}
