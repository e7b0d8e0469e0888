"""Many users, learned: every user's learner with one shared price, against the exact answers.

``qgreedyucb manyusers --full`` runs three parts (:data:`PARTS`), each learner on the same
arrivals as the exact policy it is scored against (:func:`~qgreedyucb.users.learning.learn`):

- ``budget``: 10 users (5 distinct systems, 2 copies each) under a power budget E of 95% of
  their unconstrained total power; Q-greedyUCB and Q-learning per user with one multiplier
  lambda_t (``pid``), and ``certainty``; 10 seeds of 10**7 slots. Targets: the best
  model-free learner within 2% of D*(E) and 0.5% of E, ``certainty`` within 0.5% and 0.1%.
- ``capacity``: 100 users (the 5 systems with a drop penalty of 5, 20 copies each) and a
  capacity of 90% of their mean total arrivals, every learner pooled over copies:
  ``certainty`` (the exact index of its estimate), ``wiql``, Q-learning and Q-greedyUCB (one
  price nu_t); 10 seeds of 10**6 slots. Target: ``certainty`` within 1% of the exact index
  policy's cost in every seed.
- ``scaling``: N = 10, 100, 1000 of those users under the same capacity share, ``certainty``
  and Q-learning with and without pooling (``certainty`` without pooling up to
  :data:`UNPOOLED_CERTAINTY_USERS`); 2 seeds of 10**6 slots: the slots until the learned joint
  policy's cost is within 1% of the index policy's for good, and the speed in user-slots per
  second.

Every seed's run is a file of ``OUT/results`` (written atomically when it ends; running again
resumes); the table goes to ``manyusers.md``, ``.csv``, ``.json``; figures to
``OUT/figures``: the learned joint policy's cost per user against slots, and the price.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..errors import QGreedyUCBError
from ..io import output_folder, write_json_atomic, write_text_atomic
from ..parallel import check_workers, map_unordered
from .base import Study, StudyResult, interval_of, interval_text
from .budget import percent

FIVE = (
    "B=12,M=5,alpha=0.4,C=5; B=10,M=4,alpha=0.3,C=4; B=8,M=3,alpha=0.5,C=3; "
    "B=14,M=6,alpha=0.25,C=5; B=6,M=2,alpha=0.45,C=2"
)
DROPPING = ";".join(f"{u.strip()},drop_penalty=5" for u in FIVE.split(";"))
BUDGET_SHARE = 0.95  # E: this share of the users' unconstrained total power
CAPACITY_SHARE = 0.9  # C_tot: this share of their mean total arrivals
# part -> (users, copies per N, learners as (algo, pool))
PARTS: dict[str, dict[str, Any]] = {
    "budget": {"users": FIVE, "copies": (2,), "coupling": "budget",
               "learners": (("qgreedyucb", False), ("qlearning", False), ("certainty", False))},
    "capacity": {"users": DROPPING, "copies": (20,), "coupling": "capacity",
                 "learners": (("certainty", True), ("wiql", True), ("qlearning", True),
                              ("qgreedyucb", True))},
    "scaling": {"users": DROPPING, "copies": (2, 20, 200), "coupling": "capacity",
                "learners": (("certainty", True), ("certainty", False), ("qlearning", True),
                             ("qlearning", False))},
}  # fmt: skip
MODES = {
    "quick": {"budget": (10**5, 3), "capacity": (10**4, 3), "scaling": (10**4, 2)},
    "full": {"budget": (10**7, 10), "capacity": (10**6, 10), "scaling": (10**6, 2)},
}
MODEL_FREE_TARGET, CERTAINTY_TARGET = (0.02, 0.005), (0.005, 0.001)
SCORE_SLOTS = 20_000
PLANNING_WORK = 4.0  # a certainty run's time over a model-free one's of as many user-slots
# certainty without pooling plans on N distinct estimates; at N = 1000 one plan (the index
# policy of 1000 distinct systems) takes about 2 minutes here: it runs up to this N
UNPOOLED_CERTAINTY_USERS = 100
VERSION = 1  # bump when a stored run's numbers would change


@dataclass(frozen=True)
class Point:
    """One seed's run of the study: its part, N, learner, pooling, slots and seed."""

    part: str
    copies: int
    algo: str
    pool: bool
    steps: int
    seed: int

    @property
    def id(self) -> str:
        """A digest of everything that makes the run's numbers (its file's name)."""
        text = json.dumps({**self.__dict__, "version": VERSION}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def work(self) -> float:
        """A rough measure of the run's work in user-slots, to start the longest first: its
        slots, :data:`PLANNING_WORK` times over for ``certainty`` (it plans as it learns),
        and under a capacity the simulated score of each checkpoint."""
        from ..users.learning import checkpoints

        n = n_users(self.part, self.copies)
        work = n * self.steps * (PLANNING_WORK if self.algo == "certainty" else 1.0)
        if PARTS[self.part]["coupling"] == "capacity":
            work += n * (len(checkpoints(self.steps)) + 2) * 1.1 * min(SCORE_SLOTS, self.steps)
        return work

    def setup(self) -> Any:
        """The run's :class:`~qgreedyucb.users.learning.LearnSetup`."""
        from ..users.exact import solve_decomposed
        from ..users.learning import LearnSetup
        from ..users.system import system_from_text

        part = PARTS[self.part]
        system = system_from_text(part["users"], self.copies)
        if part["coupling"] == "budget":
            budget = BUDGET_SHARE * solve_decomposed(system).power
            return LearnSetup(system, self.algo, power_budget=budget, pool=self.pool)
        capacity = int(CAPACITY_SHARE * sum(u.mean_arrivals for u in system.users))
        system = system_from_text(part["users"], self.copies, capacity=capacity)
        return LearnSetup(system, self.algo, pool=self.pool)


def n_users(part: str, copies: int) -> int:
    """The users of ``part`` at ``copies`` copies of each of its systems."""
    return copies * len(PARTS[part]["users"].split(";"))


def _task(point: Point) -> dict[str, Any]:
    """One seed's run as its stored record."""
    from ..users.learning import LearnResult, references, run_seed

    setup = point.setup()
    run = run_seed((setup, point.seed, point.steps, min(SCORE_SLOTS, point.steps)))
    refs = references(setup)
    numbers = LearnResult(setup, point.steps, [run], refs, run["seconds"]).per_seed(run)
    return {
        "id": point.id,
        "point": point.__dict__,
        **numbers,
        **refs,
        "power_budget": setup.power_budget,
        "capacity": setup.system.capacity,
        "n_users": setup.system.n_users,
        "seconds": run["seconds"],
        "simulated_seconds": run["simulated_seconds"],
        "path": {k: np.asarray(v).tolist() for k, v in run["path"].items()},
    }


def run_points(
    points: list[Point],
    store: Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    progress: bool = True,
    force: bool = False,
) -> list[dict[str, Any]]:
    """Run the points not stored in ``store`` yet (all with ``force``), each written
    atomically as it ends; returns the records computed."""
    from tqdm import tqdm

    from ..experiments.backends import map_calls

    store.mkdir(parents=True, exist_ok=True)
    todo = sorted(unstored(points, store, force), key=lambda q: -q.work)  # longest first
    bar = tqdm(total=sum(q.steps for q in todo), desc="manyusers", unit="slot", unit_scale=True,
               file=sys.stderr, disable=not (progress and todo), dynamic_ncols=True)  # fmt: skip
    done = []
    try:
        for i, record in map_calls(_task, todo, backend=backend, workers=workers,
                                   progress=bar.update, sizes=[q.steps for q in todo]):  # fmt: skip
            write_json_atomic(store / f"{todo[i].id}.json", record)
            done.append(record)
    finally:
        bar.close()
    return done


def unstored(points: list[Point], store: Path, force: bool = False) -> list[Point]:
    """The points ``store`` holds no record of yet (all of them with ``force``)."""
    return [q for q in points if force or not (store / f"{q.id}.json").exists()]


def warm_loops(points: list[Point], workers: int) -> int:
    """Compile the distinct loops of the points' learners into the machine's loop cache
    before they run, in parallel (one a worker), so that the runs only read them; nothing
    when the cache is off (each worker then compiles its own) or one worker would do it.
    Returns how many distinct learners there are."""
    from ..learn.kernel import cache_dir

    first: dict[tuple[str, str, bool], Point] = {}
    for q in points:
        first.setdefault((q.part, q.algo, q.pool), q)
    if workers > 1 and cache_dir() is not None:
        for _ in map_unordered(_warm_task, [first[k] for k in sorted(first)], workers=workers):
            pass
    return len(first)


def _warm_task(point: Point) -> None:
    from ..users.learning import make_learner

    make_learner(point.setup(), point.seed).advance(0)  # compiles, plays no slot


# the reproduction's parts: the budget part and the capacity part's certainty and Q-greedyUCB
REPORT = {
    "quick": {"budget": (10**6, 3), "capacity": (10**5, 3)},
    "full": {"budget": MODES["full"]["budget"], "capacity": MODES["full"]["capacity"]},
}
REPORT_LEARNERS = {"capacity": (("certainty", True), ("qgreedyucb", True))}


def report_points(mode: str, steps: int | None = None, seeds: int | None = None) -> list[Point]:
    """The points the reproduction runs in ``mode`` (a custom size caps each part's)."""
    sizes = REPORT["full" if mode == "full" else "quick"]
    out = []
    for part, (n_steps, n_seeds) in sizes.items():
        n_steps = min(n_steps, steps) if steps is not None else n_steps
        n_seeds = min(n_seeds, seeds) if seeds is not None else n_seeds
        for copies in PARTS[part]["copies"]:
            for algo, pool in REPORT_LEARNERS.get(part, PARTS[part]["learners"]):
                out += [Point(part, copies, algo, pool, n_steps, s) for s in range(n_seeds)]
    return out


class ManyUsersStudy(Study):
    """The many-users study (see the module text)."""

    name = "manyusers"
    modes: ClassVar[dict[str, dict[str, Any]]] = MODES
    choices = ("parts",)

    def plan(
        self, mode: str, *, steps: int | None = None, seeds: int | None = None, **choices: Any
    ) -> list[Any]:
        parts = self.chosen(choices)["parts"] or list(PARTS)
        for p in parts:
            if p not in PARTS:
                raise QGreedyUCBError(f"part={p!r}: unknown; allowed: {', '.join(PARTS)}")
        out = []
        for p in parts:
            slots, n_seeds = self.mode(mode)[p]
            slots, n_seeds = steps or slots, seeds or n_seeds
            for copies in PARTS[p]["copies"]:
                for algo, pool in PARTS[p]["learners"]:
                    n = n_users(p, copies)
                    if algo == "certainty" and not pool and n > UNPOOLED_CERTAINTY_USERS:
                        continue
                    out += [Point(p, copies, algo, pool, slots, s) for s in range(n_seeds)]
        return out

    def run(
        self,
        out: str | Path | None = None,
        *,
        mode: str = "quick",
        steps: int | None = None,
        seeds: int | None = None,
        backend: str = "local",
        workers: int | None = None,
        progress: bool = True,
        force: bool = False,
        **choices: Any,
    ) -> StudyResult:
        from ..experiments.store import claim_output

        start = time.perf_counter()
        points = self.plan(mode, steps=steps, seeds=seeds, **choices)
        for p in {(q.part, q.copies, q.algo, q.pool) for q in points}:
            Point(*p, 1, 0).setup()  # refuses a bad point before any work
        root = output_folder(self.name if out is None else out)
        with claim_output(root, force=force, kind=self.name):
            if backend == "local":
                warm_loops(unstored(points, root / "results", force), check_workers(workers))
            run_points(points, root / "results", backend=backend, workers=workers,
                       progress=progress, force=force)  # fmt: skip
            rows, written = self.write(root, root / "results", points)
        return StudyResult(root, rows, written, time.perf_counter() - start, self.table,
                           self.verdict(rows))  # fmt: skip

    def write(
        self, out: Path, results: Path, experiments: list[Any], figure_dir: Path | None = None
    ) -> tuple[list[dict[str, Any]], list[Path]]:
        import pandas as pd

        from ..io import atomic_path

        records = [json.loads((results / f"{q.id}.json").read_text()) for q in experiments]
        rows = table(records)
        said = self.verdict(rows)
        text = self.to_markdown(rows) + ("\n" + said if said else "")
        write_text_atomic(out / self.table, text + "\n")
        write_json_atomic(out / f"{self.name}.json", {"rows": rows})
        with atomic_path(out / f"{self.name}.csv") as tmp:
            pd.json_normalize(rows).to_csv(tmp, index=False)
        figures = draw(records, (figure_dir or out / "figures"))
        return rows, figures

    def to_markdown(self, rows: list[dict[str, Any]]) -> str:
        return to_markdown(rows)

    def verdict(self, rows: list[dict[str, Any]]) -> str | None:
        return verdict(rows)


def table(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A row per (part, N, learner, pooling): means over seeds with intervals."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in records:
        p = r["point"]
        groups.setdefault((p["part"], r["n_users"], p["algo"], p["pool"]), []).append(r)
    rows = []
    for (part, n, algo, pool), runs in groups.items():
        row: dict[str, Any] = {"part": part, "n_users": n, "algo": algo, "pool": pool,
                               "steps": runs[0]["point"]["steps"], "seeds": len(runs)}  # fmt: skip
        for key in ("cost_per_user", "final_cost_per_user", "coupled_regret_per_user", "price"):
            row[key] = interval_of([r[key] for r in runs])
        ref = np.array([r["reference_cost_per_user"] for r in runs])
        final = np.array([r["final_cost_per_user"] for r in runs])
        row["reference_cost_per_user"] = float(ref.mean())
        row["bound_per_user"] = runs[0].get("bound_per_user")
        row["seeds_within"] = int(np.sum(final <= ref * 1.01 + 1e-12))
        within = [r["slots_to_within"] for r in runs]
        row["slots_to_within"] = None if None in within else int(np.median(within))
        row["user_slots_per_second"] = float(np.median([r["user_slots_per_second"] for r in runs]))
        if runs[0].get("power_budget") is not None:
            for key in ("delay_excess", "power_excess"):
                v = np.array([r[key] for r in runs])
                row[key] = {**interval_of(v), "worst": float(v[np.argmax(np.abs(v))])}
            row["optimal_delay"] = runs[0]["optimal_delay"]
            row["optimal_multiplier"] = runs[0]["optimal_multiplier"]
        row["meets"] = meets(row)
        rows.append(row)
    return rows


def meets(row: dict[str, Any]) -> bool | None:
    """Whether a row meets its part's target (None: the part sets none for it)."""
    if row["part"] == "budget":
        delay, power = CERTAINTY_TARGET if row["algo"] == "certainty" else MODEL_FREE_TARGET
        return bool(abs(row["delay_excess"]["mean"]) <= delay
                    and abs(row["power_excess"]["mean"]) <= power)  # fmt: skip
    if row["part"] == "capacity" and row["algo"] == "certainty":
        return row["seeds_within"] == row["seeds"]
    return None


def to_markdown(rows: list[dict[str, Any]], verdict_text: str | None = None) -> str:
    """The table: the budget part (excess over D*(E) and E), then the capacity parts
    (cost against the index policy and the bound)."""
    lines = ["# Many users, learned", ""]
    budget = [r for r in rows if r["part"] == "budget"]
    if budget:
        r0 = budget[0]
        lines += [
            f"N = {r0['n_users']}, E = {BUDGET_SHARE:.0%} of the unconstrained total power; "
            f"{r0['steps']:.0e} slots, {r0['seeds']} seeds; D* = {r0['optimal_delay']:.4f}, "
            f"λ* = {r0['optimal_multiplier']:.4f} (the exact decomposition).",
            "",
            "| learner | delay excess [95% CI] | worst | power excess [95% CI] | worst | λ_t | "
            "M user-slots/s | target |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in budget:
            lines.append(
                f"| {r['algo']} | {percent(r['delay_excess'])} | {r['delay_excess']['worst']:+.2%} "
                f"| {percent(r['power_excess'])} | {r['power_excess']['worst']:+.2%} | "
                f"{r['price']['mean']:.3f} | {r['user_slots_per_second'] / 1e6:.3g} | "
                f"{'yes' if r['meets'] else 'no'} |"
            )
        lines.append("")
    capped = [r for r in rows if r["part"] != "budget"]
    if capped:
        lines += [
            f"Capacity {CAPACITY_SHARE:.0%} of the mean total arrivals, drop penalty 5; cost per "
            "user a slot: over the run, and of the learned joint policy at the end (exact where "
            f"the product fits, else {SCORE_SLOTS:,} simulated slots on common seeds).",
            "",
            "| part | N | learner | pooled | slots | run cost | learned policy [95% CI] | index "
            "policy | bound | seeds within 1% | within 1% from slot | ν_t | M user-slots/s |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in capped:
            within = r["slots_to_within"]
            lines.append(
                f"| {r['part']} | {r['n_users']} | {r['algo']} | {'yes' if r['pool'] else 'no'} "
                f"| {r['steps']:.0e} | {r['cost_per_user']['mean']:.4f} | "
                f"{interval_text(r['final_cost_per_user'], '{:.4f}')} | "
                f"{r['reference_cost_per_user']:.4f} | {r['bound_per_user']:.4f} | "
                f"{r['seeds_within']}/{r['seeds']} | {'—' if within is None else f'{within:,}'} "
                f"| {r['price']['mean']:.3g} | {r['user_slots_per_second'] / 1e6:.3g} |"
            )
        lines.append("")
    if verdict_text:
        lines.append(verdict_text)
    return "\n".join(lines)


def report_tables(rows: list[dict[str, Any]]) -> list[tuple[str, list[str], list[list[str]]]]:
    """The table as the reproduction report's tables: (title, header, cells) per part."""
    lines = to_markdown(rows).splitlines()
    out = []
    i = 0
    while i < len(lines):
        if lines[i].startswith("| ") and i + 1 < len(lines) and lines[i + 1].startswith("|---"):
            title = lines[i - 2] if i >= 2 else ""
            head = [c.strip() for c in lines[i].strip("|").split("|")]
            cells = []
            i += 2
            while i < len(lines) and lines[i].startswith("| "):
                cells.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            out.append((title, head, cells))
        else:
            i += 1
    return out


def verdict(rows: list[dict[str, Any]]) -> str | None:
    """The claim the paper's introduction implies, read from the rows: does Q-greedyUCB, run
    per user with a shared price, schedule many users near-optimally?"""
    out = []
    q = [r for r in rows if r["part"] == "budget" and r["algo"] == "qgreedyucb"]
    if q:
        r = q[0]
        out.append(
            f"Under a power budget ({r['n_users']} users, {r['steps']:.0e} slots, one multiplier "
            "learned by pid), "
            f"Q-greedyUCB per user is {percent(r['delay_excess'])} off D*(E) in delay and "
            f"{percent(r['power_excess'])} off E in power: it "
            + ("meets" if r["meets"] else "misses")
            + f" the {MODEL_FREE_TARGET[0]:.0%} / {MODEL_FREE_TARGET[1]:.1%} target."
        )
    c = [r for r in rows if r["part"] == "budget" and r["algo"] == "certainty"]
    if c:
        r = c[0]
        out.append(
            f"certainty (the decomposition of its estimate): {percent(r['delay_excess'])} and "
            f"{percent(r['power_excess'])} ("
            + ("meets" if r["meets"] else "misses")
            + f" {CERTAINTY_TARGET[0]:.1%} / {CERTAINTY_TARGET[1]:.1%})."
        )
    for r in (r for r in rows if r["part"] == "capacity"):
        gap = r["final_cost_per_user"]["mean"] / r["reference_cost_per_user"] - 1
        out.append(
            f"Under the capacity ({r['n_users']} users, {r['steps']:.0e} slots), {r['algo']}'s "
            "learned policy ends "
            f"{gap:+.2%} off the exact index policy ({r['seeds_within']}/{r['seeds']} seeds "
            "within 1%)."
        )
    return " ".join(out) or None


def draw(records: list[dict[str, Any]], folder: Path) -> list[Path]:
    """Per part and N: the learned joint policy's cost per user against slots (mean over
    seeds) for every learner, the reference dashed; and the price lambda_t or nu_t."""
    from ..plots import new_figure, save

    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["point"]["part"], r["n_users"]), []).append(r)
    written = []
    for (part, n), runs in sorted(groups.items()):
        fig = new_figure((11.0, 4.0))
        cost_ax, price_ax = fig.subplots(1, 2)
        learners = sorted({(r["point"]["algo"], r["point"]["pool"]) for r in runs})
        for algo, pool in learners:
            mine = [r for r in runs if (r["point"]["algo"], r["point"]["pool"]) == (algo, pool)]
            t = np.asarray(mine[0]["path"]["t"])
            label = f"{algo}{' (pooled)' if pool else ''}"
            learned = np.mean([r["path"]["learned"] for r in mine], axis=0)
            cost_ax.plot(t, learned, label=label)
            price_ax.plot(t, np.mean([r["path"]["price"] for r in mine], axis=0), label=label)
        ref = float(np.mean([r["reference_cost_per_user"] for r in runs]))
        cost_ax.axhline(ref, color="k", ls="--", label="exact reference")
        cost_ax.set_ylim(ref * 0.95, ref * 1.6)
        if part == "budget":
            price_ax.axhline(runs[0]["optimal_multiplier"], color="k", ls="--", label="λ*")
        for ax, what in ((cost_ax, "learned joint policy's cost per user"),
                         (price_ax, "λ_t" if part == "budget" else "ν_t")):  # fmt: skip
            ax.set_xscale("log")
            ax.set_xlabel("slots")
            ax.set_ylabel(what)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        cost_ax.set_title(f"{part}, N = {n}")
        written.append(save(cost_ax, folder / f"manyusers_{part}_N{n}.png"))
    return written


STUDY = ManyUsersStudy()
