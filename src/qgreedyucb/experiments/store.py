"""The results store: one folder per run, written whole or not at all.

Layout of ``--out DIR``::

    DIR/manifest.json             package and dependency versions, experiments run here
    DIR/runs/<id>/spec.json       the resolved RunSpec
    DIR/runs/<id>/trace.parquet   the checkpoints (t, average_reward, regret, greedy_gain,
                                  greedy)
    DIR/runs/<id>/summary.json    final figures, and the SHA-256 of the two other files

A run folder is written under a temporary name and renamed into place only when complete. A
folder whose files are missing, unreadable or do not match the checksums in its summary is
reported as corrupt and set aside (renamed ``.corrupt-<id>-<time>``), never used.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import tempfile
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from ..learn.runner import Trace
from .spec import RunSpec

SUMMARY_KEYS = ("final_average_reward", "regret", "greedy", "greedy_gain", "converged_at",
                "optimal_gain")
PACKAGES = ("qgreedyucb", "numpy", "scipy", "numba", "pyarrow", "pandas", "gymnasium",
            "matplotlib", "ray")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to a temporary file in the same folder, fsync, then rename over ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
        return self.runs_dir / run_id

    # --- writing -------------------------------------------------------------------------

    def write(self, spec: RunSpec, trace: Trace, wall_seconds: float | None = None) -> Path:
        """Write one complete run atomically (a temporary folder renamed into place)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.runs_dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{spec.id}-{os.getpid()}-",
                                    dir=self.runs_dir))
        try:
            (tmp / "spec.json").write_text(json.dumps(spec.to_json(), indent=1,
                                                      sort_keys=True))
            table = pa.table({
                "t": pa.array(trace.t, pa.int64()),
                "average_reward": pa.array(trace.average_reward, pa.float64()),
                "regret": pa.array(trace.regret, pa.float64()),
                "greedy_gain": pa.array(trace.greedy_gain, pa.float64()),
                "greedy": pa.array([row.tolist() for row in trace.greedy],
                                   pa.list_(pa.int64())),
            })
            pq.write_table(table, tmp / "trace.parquet")
            summary = {
                "id": spec.id, "name": spec.name, "algorithm": spec.algorithm,
                "seed": spec.seed, "steps": spec.steps,
                "final_average_reward": trace.final_average_reward,
                "regret": trace.final_regret,
                "greedy": trace.greedy[-1].tolist(),
                "greedy_gain": float(trace.greedy_gain[-1]),
                "policy_regret": float(trace.optimal_gain - trace.greedy_gain[-1]),
                "converged_at": trace.converged_at,
                "optimal_gain": trace.optimal_gain,
                "optimal_policy": trace.optimal_policy.tolist(),
                "steps_per_second": trace.steps_per_second,
                "wall_seconds": wall_seconds,
                "checkpoints": len(trace.t),
                "sha256": {"spec.json": _sha256(tmp / "spec.json"),
                           "trace.parquet": _sha256(tmp / "trace.parquet")},
            }
            (tmp / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
            for f in tmp.iterdir():
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
            target = self.path(spec.id)
            if target.exists():  # --force: replace the old folder, never merge into it
                self._set_aside(target)
            os.replace(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return target

    def write_manifest(self, experiment_name: str, source: str, n_runs: int) -> None:
        """Record versions and the experiment in ``manifest.json`` (atomically)."""
        path = self.root / "manifest.json"
        data: dict[str, Any] = {"experiments": {}}
        if path.exists():
            try:
                data = json.loads(path.read_text())
            except json.JSONDecodeError:
                data = {"experiments": {}}
        data["versions"] = versions()
        data.setdefault("experiments", {})[experiment_name] = {
            "source": source, "runs": n_runs, "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        write_json_atomic(path, data)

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
        missing = [k for k in SUMMARY_KEYS if k not in summary]
        if missing:
            return f"summary.json lacks {missing[0]}"
        for name, digest in summary.get("sha256", {}).items():
            f = folder / name
            if not f.exists():
                return f"missing file {name}"
            if _sha256(f) != digest:
                return f"{name} does not match its checksum"
        if "trace.parquet" not in summary.get("sha256", {}):
            return "summary.json has no checksum for trace.parquet"
        return None

    def complete(self, spec: RunSpec) -> bool:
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
        """Remove temporary folders left by writers that died (their process is gone)."""
        removed = 0
        if not self.runs_dir.is_dir():
            return removed
        for folder in self.runs_dir.glob(".tmp-*"):
            parts = folder.name.split("-")
            pid = int(parts[2]) if len(parts) > 2 and parts[2].isdigit() else -1
            if pid == os.getpid():
                continue
            try:
                os.kill(pid, 0)
                alive = pid > 0
            except (ProcessLookupError, PermissionError, OverflowError):
                alive = False
            if not alive:
                shutil.rmtree(folder, ignore_errors=True)
                removed += 1
        return removed

    def discard(self, run_id: str) -> None:
        """Set a (corrupt) run folder aside so that it is recomputed."""
        if self.path(run_id).exists():
            self._set_aside(self.path(run_id))

    def summary(self, run_id: str) -> dict[str, Any]:
        return dict(json.loads((self.path(run_id) / "summary.json").read_text()))

    def spec(self, run_id: str) -> RunSpec:
        return RunSpec.from_json(json.loads((self.path(run_id) / "spec.json").read_text()))

    def trace_table(self, run_id: str) -> Any:
        import pyarrow.parquet as pq

        return pq.read_table(self.path(run_id) / "trace.parquet")


def variant_label(algorithm: str, settings: dict[str, Any]) -> str:
    """``algorithm`` or, with non-default settings, e.g. ``qlearning(epsilon=0.1)``."""
    from ..learn.registry import ALGORITHMS

    defaults = ALGORITHMS[algorithm].settings().as_dict()
    changed = [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
               for k, v in settings.items() if defaults.get(k) != v]
    return f"{algorithm}({', '.join(changed)})" if changed else algorithm


def load_results(root: str | os.PathLike[str]) -> tuple[Any, Any]:
    """Everything in a results folder as two pandas DataFrames.

    Returns:
        ``(runs, checkpoints)``: one row per intact run (spec fields flattened, summary
        figures), and one row per checkpoint of every run (``id``, ``t``, ``average_reward``,
        ``regret``, ``greedy_gain``, ``policy_regret``). Corrupt folders are skipped, with a
        warning naming them.
    """
    import warnings

    import pandas as pd

    store = ResultStore(root)
    good, bad = store.scan()
    for p in bad:
        warnings.warn(f"{store.path(p.run_id)}: skipped, {p.reason}", RuntimeWarning,
                      stacklevel=2)
    rows, parts = [], []
    for run_id in good:
        spec = store.spec(run_id)
        summary = store.summary(run_id)
        label, algorithm, settings = spec.group
        row = {"id": run_id, "name": spec.name, "system": label, "algorithm": algorithm,
               "variant": variant_label(algorithm, spec.settings), "settings": settings,
               "seed": spec.seed, "steps": spec.steps}
        row.update({f"system.{k}": v for k, v in spec.system.items() if k != "power"})
        row.update({k: summary[k] for k in ("final_average_reward", "regret", "greedy_gain",
                                            "policy_regret", "converged_at", "optimal_gain",
                                            "steps_per_second", "wall_seconds")})
        row["greedy"] = summary["greedy"]
        row["optimal_policy"] = summary["optimal_policy"]
        row["optimal"] = bool(summary["policy_regret"] <= 1e-9 * (1 + abs(summary["optimal_gain"])))
        rows.append(row)
        table = store.trace_table(run_id).to_pandas()
        table.insert(0, "id", run_id)
        table["policy_regret"] = summary["optimal_gain"] - table["greedy_gain"]
        parts.append(table)
    runs = pd.DataFrame(rows)
    checkpoints = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(
        columns=["id", "t", "average_reward", "regret", "greedy_gain", "greedy",
                 "policy_regret"])
    if len(runs):
        runs["converged_at"] = runs["converged_at"].astype("Int64")
    return runs, checkpoints
