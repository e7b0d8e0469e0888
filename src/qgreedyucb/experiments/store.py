"""The results store: one folder per run, written whole or not at all.

Layout of ``--out DIR``::

    DIR/manifest.json             package and dependency versions, experiments run here
    DIR/runs/<id>/spec.json       the resolved RunSpec
    DIR/runs/<id>/trace.parquet   the checkpoints (TRACE_COLUMNS: t, average_reward, regret,
                                  coupled_regret, greedy_gain, greedy; under a power budget
                                  also BUDGET_COLUMNS: delay, power, delay_excess,
                                  power_excess, multiplier, policy_delay, policy_power)
    DIR/runs/<id>/summary.json    the run's final numbers (SUMMARY_KEYS; under a budget also
                                  BUDGET_SUMMARY, with changing traffic ``phases``), and the
                                  SHA-256 of the two other files
    DIR/statistics.csv, .json     per group of runs (system, learner, settings): each metric's
                                  mean and 95% bootstrap interval over seeds
                                  (experiments.execute.write_tables; the .json adds the pairs)
    DIR/paired_regret.csv         Q-greedyUCB against each baseline on the same arrivals
    DIR/figures/                  qgreedyucb plot / run (PNG and SVG)

A run folder is written under a temporary name and renamed into place only when complete. A
folder whose files are missing, unreadable or do not match the checksums in its summary is
reported as corrupt and set aside (renamed ``.corrupt-<id>-<time>``), never used.

What is never touched: a folder that is not empty and holds no ``manifest.json`` of ours is
refused (unless ``force``); a temporary folder is removed only when it holds the writer token
this module wrote into it and its writer process is gone. One process at a time writes into a
results folder (an exclusive lock on ``DIR/.qgreedyucb.lock``); another waits for it.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import platform
import secrets
import shutil
import socket
import tempfile
import time
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from ..errors import QGreedyUCBError, QGreedyUCBWarning
from ..io import WRITE_PROBE, check_writable, output_folder, write_json_atomic
from ..learn.config import variant_label
from ..learn.runner import Trace
from .spec import RunSpec

# Every key of summary.json that a reader uses: a folder missing one is corrupt.
SUMMARY_KEYS = (
    "id",
    "name",
    "algorithm",
    "seed",
    "steps",
    "final_average_reward",
    "regret",
    "coupled_regret",
    "greedy",
    "greedy_gain",
    "policy_regret",
    "converged_at",
    "optimal_gain",
    "optimal_policy",
    "steps_per_second",
    "wall_seconds",
    "sha256",
)
# What a run records, by version: 2 reads the greedy policy off the table the learner acts on
# (Q-greedyUCB's Q-hat; version 1, without the key, read Q for every plain learner). A run
# whose recorded policies would read differently now is outdated (see ResultStore.check).
RECORD = 2
MANIFEST = "manifest.json"
LOCK = ".qgreedyucb.lock"
WRITER = ".writer"  # the token inside a temporary run folder that proves it is ours
MARK = "qgreedyucb"  # manifest.json["created_by"]
PACKAGES = (
    "qgreedyucb",
    "numpy",
    "scipy",
    "numba",
    "pyarrow",
    "pandas",
    "gymnasium",
    "matplotlib",
    "ray",
)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def versions() -> dict[str, str | None]:
    """Versions of the toolkit, its dependencies and Python."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


@dataclass(frozen=True)
class Problem:
    """A run folder that could not be used, and why."""

    run_id: str
    reason: str


class ResultStore:
    """Runs on disk under ``root``.

    Args:
        root: the results folder (created when needed).
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.runs_dir = self.root / "runs"

    def path(self, run_id: str) -> Path:
        """The folder of run ``run_id``."""
        return self.runs_dir / run_id

    # --- writing -------------------------------------------------------------------------

    def write(self, spec: RunSpec, trace: Trace, wall_seconds: float | None = None) -> Path:
        """Write one complete run atomically (a temporary folder renamed into place)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.runs_dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{spec.id}-", dir=self.runs_dir))
        try:
            (tmp / WRITER).write_text(
                json.dumps(
                    {
                        "created_by": MARK,
                        "pid": os.getpid(),
                        "host": socket.gethostname(),
                        "token": secrets.token_hex(8),
                    }
                )
            )
            (tmp / "spec.json").write_text(json.dumps(spec.to_json(), indent=1, sort_keys=True))
            table = pa.table(
                {
                    "t": pa.array(trace.t, pa.int64()),
                    "average_reward": pa.array(trace.average_reward, pa.float64()),
                    "regret": pa.array(trace.regret, pa.float64()),
                    "coupled_regret": pa.array(trace.coupled_regret, pa.float64()),
                    "greedy_gain": pa.array(trace.greedy_gain, pa.float64()),
                    "greedy": pa.array(
                        [row.tolist() for row in trace.greedy], pa.list_(pa.int64())
                    ),
                    **{k: pa.array(v, pa.float64()) for k, v in trace.budget_columns().items()},
                }
            )
            pq.write_table(table, tmp / "trace.parquet")
            summary = {
                "id": spec.id,
                "name": spec.name,
                "algorithm": spec.algorithm,
                "steps": spec.steps,
                **trace.summary(checkpoints=False),
                "record": RECORD,
                "wall_seconds": wall_seconds,
                "checkpoints": len(trace.t),
                "sha256": {
                    "spec.json": _sha256(tmp / "spec.json"),
                    "trace.parquet": _sha256(tmp / "trace.parquet"),
                },
            }
            (tmp / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
            (tmp / WRITER).unlink()
            for f in tmp.iterdir():
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
            target = self.path(spec.id)
            self._put_in_place(tmp, target, spec.id)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return target

    def write_manifest(self, experiment_name: str, source: str, n_runs: int) -> None:
        """Record versions and the experiment in ``manifest.json`` (atomically)."""
        data = read_manifest(self.root) or new_manifest("results")
        data["versions"] = versions()
        data.setdefault("experiments", {})[experiment_name] = {
            "source": source,
            "runs": n_runs,
            "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        write_json_atomic(self.root / MANIFEST, data)

    def _put_in_place(self, tmp: Path, target: Path, run_id: str) -> None:
        """Rename a finished temporary run folder into place. An intact run there (``--force``
        recomputed it) is replaced whole and removed, not kept as "corrupt"; a corrupt one is
        set aside for inspection; the new folder is never merged into an old one."""
        if target.exists() and self.check(run_id) is None:
            old = target.with_name(f".replaced-{target.name}-{time.time_ns()}")
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
            return
        if target.exists():
            self._set_aside(target)
        os.replace(tmp, target)

    def _set_aside(self, folder: Path) -> Path:
        dest = folder.with_name(f".corrupt-{folder.name}-{time.time_ns()}")
        os.replace(folder, dest)
        return dest

    # --- reading -------------------------------------------------------------------------

    def check(self, run_id: str) -> str | None:
        """None when the run folder is complete and intact, else the reason it is not."""
        folder = self.path(run_id)
        if not folder.is_dir():
            return "missing"
        try:
            summary = json.loads((folder / "summary.json").read_text())
            spec = RunSpec.from_json(json.loads((folder / "spec.json").read_text()))
        except FileNotFoundError as exc:
            return f"missing file {Path(exc.filename).name}"
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            return f"unreadable: {exc}"
        if spec.id != run_id:
            return f"spec id {spec.id} does not match folder {run_id}"
        if not isinstance(summary, dict):
            return "summary.json is not a JSON object"
        missing = [k for k in SUMMARY_KEYS if k not in summary]
        if missing == ["coupled_regret"]:
            return "outdated: written before runs recorded coupled_regret; set aside and run again"
        if missing:
            return f"summary.json lacks {missing[0]}"
        if summary.get("record", 1) < RECORD and _reads_another_table(spec):
            return (
                "outdated: its greedy policies were read off Q, not the table the learner acts "
                "on; set aside and run again"
            )
        if not isinstance(summary["sha256"], dict):
            return "summary.json: sha256 is not a table of checksums"
        for name, digest in summary["sha256"].items():
            f = folder / name
            if not f.exists():
                return f"missing file {name}"
            if _sha256(f) != digest:
                return f"{name} does not match its checksum"
        if "trace.parquet" not in summary.get("sha256", {}):
            return "summary.json has no checksum for trace.parquet"
        return None

    def complete(self, spec: RunSpec) -> bool:
        """Whether the run is stored whole and intact."""
        return self.check(spec.id) is None

    def scan(self, repair: bool = False) -> tuple[list[str], list[Problem]]:
        """Ids of intact runs, and the problems found (set aside when ``repair``)."""
        good: list[str] = []
        bad: list[Problem] = []
        if not self.runs_dir.is_dir():
            return good, bad
        for folder in sorted(self.runs_dir.iterdir()):
            if folder.name.startswith("."):
                continue
            reason = self.check(folder.name)
            if reason is None:
                good.append(folder.name)
            else:
                bad.append(Problem(folder.name, reason))
                if repair:
                    self._set_aside(folder)
        return good, bad

    def clean_temporary(self) -> int:
        """Remove temporary run folders whose writer is provably gone.

        Only a folder named ``.tmp-*`` that holds this module's writer token (written first
        thing into every temporary folder) from a process of this host that no longer runs is
        removed; anything else is left alone.
        """
        removed = 0
        if not self.runs_dir.is_dir():
            return removed
        for folder in self.runs_dir.glob(".tmp-*"):
            try:
                writer = json.loads((folder / WRITER).read_text())
                ours = (
                    isinstance(writer, dict)
                    and writer.get("created_by") == MARK
                    and isinstance(writer.get("pid"), int)
                    and writer.get("token")
                )
            except (OSError, ValueError):
                continue
            if not ours or writer.get("host") != socket.gethostname():
                continue
            if _alive(writer["pid"]):
                continue
            shutil.rmtree(folder, ignore_errors=True)
            removed += 1
        return removed

    def discard(self, run_id: str) -> None:
        """Set a (corrupt) run folder aside so that it is recomputed."""
        if self.path(run_id).exists():
            self._set_aside(self.path(run_id))

    def summary(self, run_id: str) -> dict[str, Any]:
        """A stored run's ``summary.json``."""
        return dict(json.loads((self.path(run_id) / "summary.json").read_text()))

    def spec(self, run_id: str) -> RunSpec:
        """A stored run's spec."""
        return RunSpec.from_json(json.loads((self.path(run_id) / "spec.json").read_text()))

    def trace_table(self, run_id: str) -> Any:
        """A stored run's checkpoints (``trace.parquet``) as a pyarrow Table."""
        import pyarrow.parquet as pq

        return pq.read_table(self.path(run_id) / "trace.parquet")


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # it exists, under another user
    except OverflowError:
        return False
    return True


def new_manifest(kind: str) -> dict[str, Any]:
    """A new folder's manifest: who made it, what kind of folder it is, and the versions."""
    return {"created_by": MARK, "kind": kind, "versions": versions(), "experiments": {}}


def read_manifest(root: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The folder's ``manifest.json``, None when there is none.

    Raises:
        QGreedyUCBError: the file is not valid JSON or not one of ours; nothing is replaced.
    """
    path = Path(root) / MANIFEST
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise QGreedyUCBError(
            f"{path}: not valid JSON ({exc}); it is left as it is: move it "
            "away or choose another folder"
        ) from None
    if not isinstance(data, dict) or not (data.get("created_by") == MARK or "versions" in data):
        raise QGreedyUCBError(
            f"{path}: not a qgreedyucb manifest; this folder was not made "
            "by the toolkit: choose another folder"
        )
    return data


_HELD: dict[Path, tuple[int, int]] = {}  # folder -> (file descriptor, depth) of locks held


def _reads_another_table(spec: RunSpec) -> bool:
    """Whether a run of record version 1 recorded another greedy policy than it would now: a
    plain run (no power budget) of a learner that acts on its ``table`` (Q-greedyUCB)."""
    from ..learn.registry import ALGORITHMS

    algo = ALGORITHMS.get(spec.algorithm)
    return algo is not None and algo.acts_on == "table" and "power_budget" not in spec.settings


def _starting_file(name: str) -> bool:
    """A file another process of ours leaves while it starts in a folder (see
    :func:`claim_output`): the lock, the write probe, or the manifest's temporary file
    (:func:`.io.atomic_path`'s name for it)."""
    stem, suffix = Path(MANIFEST).stem, Path(MANIFEST).suffix
    temporary = name.startswith(f".{stem}.") and name.endswith(f".tmp{suffix}")
    return name == LOCK or name.startswith(WRITE_PROBE) or temporary


def _refuse_a_strangers(root: Path) -> None:
    """Refuse a folder that holds files and no manifest of ours (another process of ours
    may be starting there: its lock, its write probe and the temporary file of the manifest
    it is writing are ours too)."""
    if not root.is_dir() or read_manifest(root) is not None:
        return
    if not all(_starting_file(p.name) for p in root.iterdir()):
        raise QGreedyUCBError(
            f"{root}: not empty and not made by qgreedyucb (no {MANIFEST}), so its files "
            "could be overwritten; choose a new or empty folder, or add --force to write "
            "into it"
        )


@contextlib.contextmanager
def claim_output(
    out: str | os.PathLike[str], *, force: bool = False, kind: str = "results"
) -> Iterator[Path]:
    """Make ``out`` the toolkit's to write into, for the duration of the block.

    The folder may be new, empty, or one the toolkit made (it has our ``manifest.json``);
    another folder is refused unless ``force``. Writability is proven before any work, and an
    exclusive lock is held so that a second process waits (re-entrant within a process).

    Raises:
        QGreedyUCBError: the folder is someone else's, is a file, cannot be written, or its
            manifest is broken.
    """
    root = output_folder(out)
    if root.exists() and not root.is_dir():
        raise QGreedyUCBError(f"{root}: exists and is not a folder")
    key = root.resolve()
    if key in _HELD:
        fd, depth = _HELD[key]
        _HELD[key] = (fd, depth + 1)
        try:
            yield root
        finally:
            _HELD[key] = (fd, _HELD[key][1] - 1)
        return
    if not force:
        _refuse_a_strangers(root)
    check_writable(root)
    fd = os.open(root / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            warnings.warn(
                f"{root}: another qgreedyucb process is writing here; waiting for it to finish",
                QGreedyUCBWarning,
                stacklevel=3,
            )
            fcntl.flock(fd, fcntl.LOCK_EX)
        manifest = read_manifest(root)  # again: a process that held the lock may have made it
        if manifest is None:
            write_json_atomic(root / MANIFEST, new_manifest(kind))
        _HELD[key] = (fd, 1)
        try:
            yield root
        finally:
            del _HELD[key]
    finally:
        os.close(fd)  # releases the lock


TRACE_COLUMNS = ("t", "average_reward", "regret", "coupled_regret", "greedy_gain", "greedy")
# What a run under a power budget adds: per checkpoint in trace.parquet, and at the end (with
# the target) in summary.json; None / missing for runs without a budget.
BUDGET_COLUMNS = (
    "delay",
    "power",
    "delay_excess",
    "power_excess",
    "multiplier",
    "policy_delay",
    "policy_power",
)
BUDGET_SUMMARY = ("power_budget", "optimal_delay", "optimal_multiplier", "slack", *BUDGET_COLUMNS)


def load_results(
    root: str | os.PathLike[str], ids: Iterable[str] | None = None, *, warn: bool = True
) -> tuple[Any, Any]:
    """Everything in a results folder (or only the runs ``ids``) as two pandas DataFrames.

    Returns:
        ``(runs, checkpoints)``: one row per intact run (spec fields flattened, summary
        figures, ``group``: the runs that differ only in their seed, ``pairing``: the runs
        on the same system with the same steps and checkpoints, whose seeds share arrivals),
        and one row per checkpoint of every run (``id``, ``t``, ``average_reward``,
        ``regret``, ``coupled_regret``, ``greedy_gain``, ``policy_regret``). Corrupt folders
        are skipped, with a warning naming them (``warn=False``: silently;
        :meth:`ResultStore.scan` lists them).
    """
    import pandas as pd

    store = ResultStore(root)
    good, bad = store.scan()
    if ids is not None:
        wanted = set(ids)
        good = [i for i in good if i in wanted]
        bad = [p for p in bad if p.run_id in wanted]
    if warn:
        for p in bad:
            warnings.warn(
                f"{store.path(p.run_id)}: skipped, {p.reason}", QGreedyUCBWarning, stacklevel=2
            )
    rows, parts = [], []
    for run_id in good:
        spec = store.spec(run_id)
        summary = store.summary(run_id)
        table = store.trace_table(run_id).to_pandas()
        missing = [c for c in TRACE_COLUMNS if c not in table.columns]
        if missing:
            if warn:
                warnings.warn(
                    f"{store.path(run_id)}: skipped, trace.parquet lacks {missing[0]}",
                    QGreedyUCBWarning,
                    stacklevel=2,
                )
            continue
        row = _run_row(run_id, spec, summary)
        rows.append(row)
        table.insert(0, "id", run_id)
        table["policy_regret"] = phase_gains(summary, table["t"].to_numpy()) - table["greedy_gain"]
        parts.append(table)
    runs = pd.DataFrame(rows)
    checkpoints = (
        pd.concat(parts, ignore_index=True)
        if parts
        else pd.DataFrame(columns=["id", *TRACE_COLUMNS, "policy_regret"])
    )
    if len(runs):
        runs["converged_at"] = runs["converged_at"].astype("Int64")
        _unique_labels(runs)
    return runs, checkpoints


def _run_row(run_id: str, spec: RunSpec, summary: dict[str, Any]) -> dict[str, Any]:
    """A run's row in :func:`load_results`: its spec flattened and its summary's figures."""
    row = {
        "id": run_id,
        "name": spec.name,
        "group": spec.group_id,
        "pairing": spec.pairing_id,
        "system": spec.label,
        "algorithm": spec.algorithm,
        "variant": variant_label(spec.algorithm, spec.settings),
        "settings": json.dumps(spec.settings, sort_keys=True),
        "seed": spec.seed,
        "steps": spec.steps,
        "checkpoints_per_decade": spec.checkpoints_per_decade,
    }
    row.update(
        {
            f"system.{k}": json.dumps(v) if isinstance(v, list) else v
            for k, v in spec.system.items()
            if k != "power"
        }
    )  # text: groupable
    row.update(
        {
            k: summary[k]
            for k in (
                "final_average_reward",
                "regret",
                "coupled_regret",
                "greedy_gain",
                "policy_regret",
                "converged_at",
                "optimal_gain",
                "steps_per_second",
                "wall_seconds",
            )
        }
    )
    row.update({k: summary.get(k) for k in BUDGET_SUMMARY})
    row["phases"] = summary.get("phases")
    row["greedy"] = summary["greedy"]
    row["optimal_policy"] = summary["optimal_policy"]
    row["optimal"] = bool(summary["policy_regret"] <= 1e-9 * (1 + abs(summary["optimal_gain"])))
    return row


def phase_gains(summary: dict[str, Any], t: Any) -> Any:
    """The optimal gain at each checkpoint ``t`` of a run: its phase's under changing traffic
    (phase i holds the steps start_i + 1 .. start_{i+1}, as :class:`.Trace` reads them), the
    run's otherwise."""
    import numpy as np

    phases = summary.get("phases")
    if not phases or len(phases) < 2:
        return np.full(len(t), float(summary["optimal_gain"]))
    starts = np.array([p["start"] for p in phases])
    gains = np.array([float(p["optimal_gain"]) for p in phases])
    return gains[(np.searchsorted(starts, np.asarray(t), side="left") - 1).clip(0)]


def _unique_labels(runs: Any) -> None:
    """Make ``system`` one label per pairing and ``variant`` one label per group, adding
    what differs (steps, checkpoints) where the readable labels would coincide."""
    for column, key in (("system", "pairing"), ("variant", "group")):
        scope = ["pairing"] if column == "variant" else []
        for _, g in runs.groupby([*scope, column], sort=False):
            if g[key].nunique() < 2:
                continue
            for k, sub in g.groupby(key, sort=False):
                first = sub.iloc[0]
                runs.loc[sub.index, column] = (
                    f"{first[column]} [steps={first['steps']:.0e}, "
                    f"cp={first['checkpoints_per_decade']}, {str(k)[:6]}]"
                )
