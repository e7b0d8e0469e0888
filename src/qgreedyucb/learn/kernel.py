"""The one compiled simulation loop every learner shares.

:func:`make_advance` builds the loop around an algorithm's own ``act`` and ``update``;
Numba compiles one specialised loop per algorithm, so there is no per-step dispatch and the
loop itself is written once. The
environment half samples the successor from the MDP's rows with its own random stream (one
uniform per step, whatever the agent does: the same seed gives every algorithm the same
arrivals); the agent half only sees ``(s, a, r, s')``.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import os
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from ..caches import process_cache, register
from ..errors import QGreedyUCBWarning
from .common import ix
from .rng import uniform


@process_cache
def loop_jit(cache: bool = False) -> Any:
    """``njit(_nrt=False)`` where this Numba accepts it, else plain ``njit`` (one warning).

    ``_nrt`` is a private Numba option (checked on the releases pinned in pyproject.toml);
    the loop allocates nothing, so without reference counting it is 2-3x faster. A Numba
    that refuses the option only costs speed, never correctness.
    """
    try:
        probe = njit(_nrt=False)(lambda x: x + 1)  # type: ignore[call-overload]
        probe(1)
    except Exception as exc:  # Numba reports an unknown option at compile time
        warnings.warn(
            f"this Numba refuses _nrt=False ({type(exc).__name__}: {exc}); the "
            "learner loop runs with reference counting, 2-3x slower",
            QGreedyUCBWarning,
            stacklevel=3,
        )
        return functools.partial(njit, cache=cache)
    return functools.partial(njit, _nrt=False, cache=cache)


@njit(inline="always")
def successor(next_prob: np.ndarray, s: int, a: int, u: float) -> int:
    """The successor slot ``k`` of ``(s, a)`` that the uniform ``u`` picks (inverse CDF).

    For rows whose slots of probability 0 all come last (padding; every system of the
    paper): a ``u`` above the row's rounded sum takes the last slot of positive probability,
    never padding.
    """
    last = next_prob.shape[2] - 1
    row, col = ix(s), ix(a)
    k = 0
    acc = next_prob[row, col, 0]
    while u >= acc and k < last and next_prob[row, col, ix(k + 1)] > 0.0:
        k += 1
        acc += next_prob[row, col, ix(k)]
    return k


@njit(inline="always")
def successor_with_gaps(next_prob: np.ndarray, s: int, a: int, u: float) -> int:
    """:func:`successor` for rows with slots of probability 0 among positive ones (the
    general system: an outcome the current channel or arrival state cannot produce): those
    are passed over, and a ``u`` above the row's rounded sum takes the last slot of positive
    probability."""
    last = next_prob.shape[2] - 1
    row, col = ix(s), ix(a)
    k = 0
    acc = next_prob[row, col, 0]
    while u >= acc and k < last:
        k += 1
        acc += next_prob[row, col, ix(k)]
    while next_prob[row, col, ix(k)] <= 0.0 and k > 0:
        k -= 1
    return k


def has_gaps(next_prob: np.ndarray, valid: np.ndarray) -> bool:
    """Whether a valid pair's row has a slot of probability 0 before one of positive
    probability (then the loop needs :func:`successor_with_gaps`)."""
    positive = next_prob[valid] > 0.0
    # a gap: a zero with a positive slot somewhere after it
    later = np.flip(np.logical_or.accumulate(np.flip(positive, axis=1), axis=1), axis=1)
    return bool(np.any(~positive[:, :-1] & later[:, 1:]))


@process_cache
def make_advance(
    act: Any,
    update: Any,
    shared_law: bool = False,
    gaps: bool = False,
    recipe: tuple[Any, ...] | None = None,
) -> Any:
    """The compiled loop specialised to one algorithm's ``act`` and ``update`` (cached).

    ``act(s, t, Q, table, counts, scalars, valid, n_valid, params, work, rng) -> a`` and
    ``update(s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params,
    work, rng)`` (``outcome`` the successor slot k drawn, the exogenous outcome; ``work`` the
    learner's own tuple of arrays, see :meth:`Algorithm.workspace`) are captured by the loop
    rather than passed in, so Numba inlines them into it; and the loop runs without reference
    counting (it allocates nothing), so the arrays handed to the inlined helpers cost no
    atomic operations. Each choice is worth 2-3x (measured).

    Beside the learner, a shadow copy of the system follows the exact optimum (its rows of
    the MDP's arrays: ``shadow_next`` and ``shadow_reward`` (S, K), ``shadow_prob``
    (S, 1, K), see :func:`policy_rows`) on the same uniforms, so it sees the same arrivals:
    ``shadow_total - total`` is the coupled regret, free of the arrivals' own noise. With
    ``shared_law`` (every valid pair of a context has the same successor probabilities, and
    the context moves with the outcome alone: :attr:`TabularMDP.exogenous`; the shadow and
    the learner start in the same context, so they stay in one) the shadow's outcome is the
    learner's, ``k``, and is not drawn again (the same number, found faster). ``gaps``: some
    row has a zero-probability slot among positive ones (:func:`has_gaps`). ``recipe``:
    how another process rebuilds ``act`` and ``update`` (:func:`.runner.recipe_kernels`);
    with it the loop comes from the disk cache when it can (:func:`_cached_loop`).
    """
    if recipe is not None:
        loop = _cached_loop(recipe, shared_law, gaps)
        if loop is not None:
            return loop
    namespace: dict[str, Any] = {
        "act": act,
        "update": update,
        "uniform": uniform,
        "ix": ix,
        "pick": successor_with_gaps if gaps else successor,
        "shared_law": shared_law,
    }
    exec(LOOP_SOURCE, namespace)  # the one definition of the loop, compiled in memory
    return loop_jit()(namespace["advance"])


# The loop's source: compiled in memory by make_advance, or written into a module of its own
# (_cached_loop) so that Numba can cache the machine code on disk.
LOOP_SOURCE = '''
def advance(steps, t, s, s_shadow, next_state, next_prob, next_reward, valid, n_valid,
            shadow_next, shadow_prob, shadow_reward, Q, table, counts, scalars, params,
            work, agent_rng, env_rng):
    """Run ``steps`` slots from global step ``t`` in state ``s`` (shadow in
    ``s_shadow``). Arrays are updated in place. Returns the new
    ``(t, s, s_shadow, sum of rewards, sum of shadow rewards)``.
    """
    total = 0.0
    shadow_total = 0.0
    for _ in range(steps):
        t += 1
        a = act(s, t, Q, table, counts, scalars, valid, n_valid, params, work, agent_rng)
        u = uniform(env_rng)
        k = pick(next_prob, s, a, u)
        s_next = next_state[ix(s), ix(a), ix(k)]
        r = next_reward[ix(s), ix(a), ix(k)]
        update(s, a, k, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params,
               work, agent_rng)
        total += r
        s = s_next
        if shared_law:
            j = k
        else:
            j = pick(shadow_prob, s_shadow, 0, u)
        shadow_total += shadow_reward[ix(s_shadow), ix(j)]
        s_shadow = shadow_next[ix(s_shadow), ix(j)]
    return t, s, s_shadow, total, shadow_total
'''

CACHED_MODULE = """# Generated by qgreedyucb: the loop of {recipe!r}, cached on disk by Numba.
from qgreedyucb.learn.common import ix
from qgreedyucb.learn.kernel import loop_jit, successor, successor_with_gaps
from qgreedyucb.learn.rng import uniform
from qgreedyucb.learn.runner import recipe_kernels

act, update = recipe_kernels({recipe!r})
pick = {pick}
shared_law = {shared_law!r}
{source}
advance = loop_jit(cache=True)(advance)
"""


def cache_dir() -> Path | None:
    """Where compiled loops are kept: ``$QGREEDYUCB_CACHE_DIR`` (empty: off) or
    ``$XDG_CACHE_HOME/qgreedyucb`` (``~/.cache/qgreedyucb``); one folder per version of the
    learners' code, Numba and Python (about 3 MB each; folders unused for 30 days are
    removed when a new one is made)."""
    root = os.environ.get("QGREEDYUCB_CACHE_DIR")
    if root == "":
        return None
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    base = Path(root) if root else Path(xdg) / "qgreedyucb"
    return base / "loops" / _code_key()


STALE_SECONDS = 30 * 86400


def _prune(folder: Path) -> None:
    """Remove the loops of other code versions that nothing has used for 30 days."""
    import shutil
    import time

    for other in folder.parent.iterdir():
        try:
            if (
                other != folder
                and other.is_dir()
                and time.time() - other.stat().st_mtime > STALE_SECONDS
            ):
                shutil.rmtree(other, ignore_errors=True)
        except OSError:
            pass


def _digest_code() -> str:
    """A digest of the code a loop inlines (every module of ``learn/``, and the many-user
    loops' ``users/learners.py`` and ``users/simulator.py``), Numba and Python."""
    import numba

    digest = hashlib.sha256(f"{numba.__version__} {sys.version}".encode())
    here = Path(__file__).parent
    users = here.parent / "users"
    for path in [*sorted(here.glob("*.py")), users / "learners.py", users / "simulator.py"]:
        digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()[:16]


# Taken as the learners' code is imported (importing ``qgreedyucb.learn`` imports every
# learner and this module together), not at a process's first compile: a file edited while a
# long command runs must not file the old code that command holds under the new code's key.
_CODE_KEY = _digest_code()


def _code_key() -> str:
    """The digest of the learners' code as this process imported it (:func:`_digest_code`): a
    cached loop is never used for other code."""
    return _CODE_KEY


@process_cache
def _cached_loop(recipe: tuple[Any, ...], shared_law: bool, gaps: bool) -> Any:
    """The loop of ``recipe`` (see :func:`.runner.recipe_kernels`) from a generated module
    whose machine code Numba caches on disk, so a new process (a Ray worker, the next
    command) loads it instead of compiling; None where that cannot be done (the caller
    compiles in memory)."""
    text = CACHED_MODULE.format(
        recipe=recipe,
        shared_law=shared_law,
        source=LOOP_SOURCE,
        pick="successor_with_gaps" if gaps else "successor",
    )
    return cached_module(text, "loop")


def cached_module(text: str, stem: str) -> Any:
    """The function ``advance`` of a generated module (``text``, whose last line compiles it
    with ``loop_jit(cache=True)``) kept in :func:`cache_dir` under a name of ``stem`` and the
    text's digest, so that every process of this machine reads its machine code from disk
    after the first compiled it; None where that cannot be done (a read-only home, a text
    that does not import, ...; one warning a process): the caller compiles in memory."""
    folder = cache_dir()
    if folder is None:
        return None
    name = f"{stem}_" + hashlib.sha256(text.encode()).hexdigest()[:20]
    path = folder / f"{name}.py"
    try:
        if not path.exists():
            if not folder.exists():
                folder.mkdir(parents=True, exist_ok=True)
                _prune(folder)
            else:
                os.utime(folder)  # in use: not stale
            tmp = folder / f".{name}.{os.getpid()}.tmp"
            tmp.write_text(text)
            os.replace(tmp, path)  # atomic: workers writing the same file agree
        spec = importlib.util.spec_from_file_location(f"qgreedyucb_{name}", path)
        if spec is None or spec.loader is None:
            return None
        module = importlib.util.module_from_spec(spec)
        # registered before it runs: Numba finds a cached function's module by its name
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        return _CheckedLoad(module.advance, folder, name)
    except Exception as exc:  # a read-only home, a recipe that does not rebuild, ...
        if not _CACHE_FAILED:
            _CACHE_FAILED.append(exc)
            warnings.warn(
                f"compiled loops are not cached on disk ({type(exc).__name__}: "
                f"{exc}); each process compiles its own (QGREEDYUCB_CACHE_DIR sets "
                "the folder, empty turns the cache off)",
                QGreedyUCBWarning,
                stacklevel=3,
            )
        return None


class _CheckedLoad:
    """A loop from the disk cache, whose machine code Numba reads at its first call: if that
    read fails (a truncated or garbled ``.nbi``/``.nbc``), one warning names the folder, the
    entry's cached files are removed (the next process writes them again) and the loop is
    compiled in memory. Any other error is the caller's and is raised as it is."""

    def __init__(self, loop: Any, folder: Path, name: str) -> None:
        self.loop, self.folder, self.name, self.checked = loop, folder, name, False

    def __getattr__(self, attr: str) -> Any:  # the dispatcher's own (stats, signatures, ...)
        return getattr(self.loop, attr)

    def __call__(self, *args: Any) -> Any:
        if self.checked:
            return self.loop(*args)
        try:
            # the first call compiles (or reads the machine code): one process of the
            # machine at a time, so two workers starting together on an empty cache do not
            # both compile; the second reads what the first wrote
            with compile_lock(self.folder, self.name):
                out = self.loop(*args)
        except Exception as exc:
            if not _from_the_disk_cache(exc):
                raise
            warnings.warn(
                f"{self.folder}: the cached machine code of {self.name} is unreadable "
                f"({type(exc).__name__}); compiled in memory, and the entry is written again",
                QGreedyUCBWarning,
                stacklevel=2,
            )
            for stale in (self.folder / "__pycache__").glob(f"{self.name}.*"):
                stale.unlink(missing_ok=True)
            self.loop = loop_jit()(self.loop.py_func)  # the same source, compiled in memory
            out = self.loop(*args)
        self.checked = True
        return out


@contextlib.contextmanager
def compile_lock(folder: Path, name: str) -> Iterator[None]:
    """Hold the machine-wide lock of the cached loop ``name`` (an ``flock`` on a file beside
    it; where there is none, as on Windows, no lock: each process may compile)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    try:
        handle = open(folder / f".{name}.lock", "a")
    except OSError:  # a read-only folder: no lock, as above
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _from_the_disk_cache(exc: BaseException) -> bool:
    """Whether an error was raised while Numba read a cached function from disk."""
    import pickle
    import traceback

    if isinstance(exc, pickle.UnpicklingError | EOFError):
        return True
    frames = traceback.extract_tb(exc.__traceback__)
    return any(f.filename.replace(os.sep, "/").endswith("numba/core/caching.py") for f in frames)


_CACHE_FAILED: list[Exception] = []  # warn once a process (a cache: qgreedyucb.caches)
register("learn.kernel._CACHE_FAILED", _CACHE_FAILED.clear)


def policy_rows(mdp: Any, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The MDP's successor, probability and reward rows of a policy: (S, K), (S, 1, K),
    (S, K), contiguous, for the loop's shadow."""
    s = np.arange(mdp.n_states)
    return (
        np.ascontiguousarray(mdp.next_state[s, policy]),
        np.ascontiguousarray(mdp.next_prob[s, policy][:, None, :]),
        np.ascontiguousarray(mdp.next_reward[s, policy]),
    )


def valid_lists(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S, A) padded valid actions per state, ascending, and (S,) their counts."""
    S, A = valid.shape
    n_valid = valid.sum(axis=1).astype(np.int64)
    lists = np.zeros((S, A), dtype=np.int64)
    for s in range(S):
        acts = np.flatnonzero(valid[s])
        lists[s, : len(acts)] = acts
    return lists, n_valid
