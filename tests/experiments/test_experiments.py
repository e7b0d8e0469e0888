"""Experiments: strict files, content ids, atomic resumable store, backends, statistics."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from qgreedyucb.cli import main
from qgreedyucb.errors import QGreedyUCBWarning
from qgreedyucb.experiments import (
    ExperimentError,
    ResultStore,
    bootstrap_ci,
    load_experiment,
    load_results,
    make_backend,
    paired_regret,
    parse_experiment,
    run_experiment,
    summarize,
)
from qgreedyucb.experiments.aggregate import bootstrap_band, paired_ratio_ci

BASE = """
name = "t"
[system]
buffer = 6
batch = 3
max_tx = 3
alpha = [0.3, 0.4]
[[algorithms]]
name = "qgreedyucb"
[[algorithms]]
name = "qlearning"
epsilon = [0.01, 0.1]
[run]
steps = 20_000
seeds = 2
"""


def write(tmp_path: Path, text: str, name: str = "exp.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def numbers(root: Path) -> pd.DataFrame:
    runs, _ = load_results(root)
    return runs.set_index("id").sort_index()[["final_average_reward", "regret", "greedy_gain"]]


def test_expansion_and_content_ids(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, BASE))
    assert len(exp.runs) == 2 * (1 + 2) * 2  # alphas x (settings) x seeds
    assert len({r.id for r in exp.runs}) == len(exp.runs)
    other = load_experiment(
        write(
            tmp_path,
            BASE.replace('name = "t"', 'name = "other"').replace("seeds = 2", "seeds = 3"),
            "b.toml",
        )
    )
    assert {r.id for r in exp.runs} <= {r.id for r in other.runs}
    # Defaults written out or left implicit give the same run.
    explicit = load_experiment(
        write(
            tmp_path,
            BASE.replace('name = "qgreedyucb"', 'name = "qgreedyucb"\nsigma = 1.0'),
            "c.toml",
        )
    )
    assert {r.id for r in explicit.runs} == {r.id for r in exp.runs}
    assert exp.runs[0].name == "B6-M3-C3-a0.3-lam1_qgreedyucb_seed0"


BAD = [
    ("colour = 1\n" + BASE, "colour: unknown key"),
    (BASE.replace("buffer = 6", "buffer = 6\nbufer = 3"), "system.bufer: unknown key"),
    (
        BASE.replace("buffer = 6", 'buffer = "six"'),
        "system.buffer: must be an integer >= 2, got 'six'",
    ),
    (
        BASE.replace("alpha = [0.3, 0.4]", "alpha = [0.3, 1.4]"),
        "system.alpha: must lie in (0, 1], got 1.4",
    ),
    (
        BASE.replace("epsilon = [0.01, 0.1]", "epsilon = [0.01, 1.5]"),
        "algorithms[1].epsilon: must lie in [0, 1], got 1.5",
    ),
    (
        BASE.replace('name = "qgreedyucb"', 'name = "qgreedyucb"\nsigma = -1'),
        "algorithms[0].sigma: must be a finite number > 0, got -1",
    ),
    (
        BASE.replace('name = "qgreedyucb"', 'name = "qgreedyucb"\nsigmaa = 1'),
        "algorithms[0].sigmaa: unknown setting of qgreedyucb",
    ),
    (
        BASE.replace('name = "qlearning"', 'name = "qlurning"'),
        "algorithms[1].name: unknown algorithm 'qlurning'",
    ),
    (
        BASE.replace("steps = 20_000", "steps = 0"),
        "run.steps: must be a whole number from 1 to 1e+12, got 0",
    ),
    (BASE.replace("steps = 20_000", 'steps = "many"'), "run.steps: must be a whole number"),
    (BASE.replace("seeds = 2", "seeds = 2\nworkers = 4"), "run.workers: unknown key"),
    (
        BASE.replace("alpha = [0.3, 0.4]", "alpha = []"),
        "system.alpha: an empty list sweeps nothing",
    ),
    (BASE.replace("[run]\nsteps = 20_000\nseeds = 2\n", ""), "run: missing"),
    (BASE.replace("max_tx = 3", "max_tx = 2"), "overflow='drop'"),
    (
        BASE.replace('name = "qgreedyucb"', 'name = "qgreedyucb"\nreference = 9'),
        "algorithms[0].reference: must be a state of the system, 0..6, got 9",
    ),
    (BASE + "\n[oops", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_experiment_files_are_refused_with_their_key_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ExperimentError) as info:
        load_experiment(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists(), "nothing runs before the file is valid"


def test_rerun_skips_complete_runs_and_force_recomputes(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, BASE))
    first = run_experiment(exp, tmp_path / "r", workers=2, progress=False)
    assert len(first.computed) == len(exp.runs)
    again = run_experiment(exp, tmp_path / "r", workers=2, progress=False)
    assert again.computed == [] and len(again.skipped) == len(exp.runs)
    before = numbers(tmp_path / "r")
    for _ in range(2):  # --force twice: intact runs are replaced, nothing piles up
        forced = run_experiment(exp, tmp_path / "r", workers=1, progress=False, force=True)
        assert len(forced.computed) == len(exp.runs) and forced.corrupt == []
    pd.testing.assert_frame_equal(before, numbers(tmp_path / "r"))
    left = sorted(p.name for p in (tmp_path / "r" / "runs").iterdir())
    assert left == sorted(r.id for r in exp.runs), "no .corrupt-* or other folder left over"
    manifest = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert manifest["versions"]["numpy"] == np.__version__
    runs, checkpoints = load_results(tmp_path / "r")
    assert len(runs) == len(exp.runs)
    assert set(checkpoints["id"]) == set(runs["id"])
    assert {"t", "average_reward", "regret", "greedy_gain", "policy_regret"} <= set(checkpoints)


def test_corrupt_or_truncated_folders_are_detected_and_recomputed(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, BASE))
    run_experiment(exp, tmp_path / "r", workers=2, progress=False)
    reference = numbers(tmp_path / "r")
    store = ResultStore(tmp_path / "r")
    ids = [r.id for r in exp.runs]
    trace = store.path(ids[0]) / "trace.parquet"
    trace.write_bytes(trace.read_bytes()[: trace.stat().st_size // 2])  # truncated
    (store.path(ids[1]) / "summary.json").write_text('{"final_average_reward": ')  # cut off
    (store.path(ids[2]) / "spec.json").unlink()
    summary = json.loads((store.path(ids[3]) / "summary.json").read_text())
    summary["sha256"]["trace.parquet"] = "0" * 64
    (store.path(ids[3]) / "summary.json").write_text(json.dumps(summary))
    _good, bad = store.scan()
    assert {p.run_id for p in bad} == set(ids[:4])
    with pytest.warns(QGreedyUCBWarning, match="skipped"):
        runs, _ = load_results(tmp_path / "r")
    assert len(runs) == len(ids) - 4, "corrupt runs are never used"
    with pytest.warns(QGreedyUCBWarning) as caught:
        report = run_experiment(exp, tmp_path / "r", workers=2, progress=False)
    said = sorted(str(w.message) for w in caught)
    assert len(said) == 4 and all("set aside and recomputed" in s for s in said)
    for run_id, why in zip(
        ids[:4],
        ["does not match its checksum", "unreadable", "missing file spec.json", "checksum"],
        strict=True,
    ):
        assert any(run_id in s and why in s for s in said), (run_id, why)
    assert sorted(p.run_id for p in report.corrupt) == sorted(ids[:4])
    assert sorted(report.computed) == sorted(ids[:4])
    pd.testing.assert_frame_equal(reference, numbers(tmp_path / "r"))


KILL = (
    BASE.replace("alpha = [0.3, 0.4]", "alpha = 0.4")
    .replace("steps = 20_000", "steps = 8_000_000")
    .replace("seeds = 2", "seeds = 4")
)


def test_sigkill_leaves_no_partial_run_and_rerun_completes(tmp_path: Path) -> None:
    path = write(tmp_path, KILL)
    exp = load_experiment(path)
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "qgreedyucb",
            "run",
            str(path),
            "--out",
            str(out),
            "--workers",
            "1",
            "--no-progress",
            "--no-plots",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    store = ResultStore(out)
    deadline = time.time() + 120
    while time.time() < deadline and len(store.scan()[0]) < 2:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    good, bad = store.scan()
    assert 2 <= len(good) < len(exp.runs), "killed in the middle"
    assert bad == [], "no partial run folder"
    visible = [p for p in store.runs_dir.iterdir() if not p.name.startswith(".")]
    assert len(visible) == len(good)
    report = run_experiment(exp, out, workers=2, progress=False)
    assert len(report.skipped) == len(good)
    assert not list(store.runs_dir.glob(".tmp-*")), "stale temporary folders are cleaned"
    whole = tmp_path / "whole"
    run_experiment(exp, whole, workers=2, progress=False)
    pd.testing.assert_frame_equal(numbers(whole), numbers(out))


def test_local_one_and_two_workers_and_ray_agree(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, BASE))
    run_experiment(exp, tmp_path / "one", workers=1, progress=False)
    run_experiment(exp, tmp_path / "two", workers=2, progress=False)
    pd.testing.assert_frame_equal(numbers(tmp_path / "one"), numbers(tmp_path / "two"))
    pytest.importorskip("ray")
    import ray

    ray_tmp = tempfile.mkdtemp(prefix="qr", dir="/tmp")  # short: Ray's socket paths
    try:
        run_experiment(
            exp, tmp_path / "ray", backend="ray", workers=2, progress=False, temp_dir=ray_tmp
        )
        # the session stays up for the next experiment, which reuses it
        assert ray.is_initialized()
        context = ray.get_runtime_context
        session = context().get_node_id(), context().get_job_id()
        run_experiment(
            exp, tmp_path / "ray2", backend="ray", workers=2, progress=False, temp_dir=ray_tmp
        )
        assert (context().get_node_id(), context().get_job_id()) == session
    finally:
        ray.shutdown()
        shutil.rmtree(ray_tmp, ignore_errors=True)
    for name in ("ray", "ray2"):
        pd.testing.assert_frame_equal(numbers(tmp_path / "one"), numbers(tmp_path / name))


@pytest.mark.slow
def test_ray_sessions_are_replaced_or_left_as_the_caller_started_them(tmp_path: Path) -> None:
    """(Slow: two more Ray starts.) A session this toolkit started is replaced for other
    settings; one the caller started is used as it is, never stopped or replaced; with a Ray
    session up, process pools spawn instead of forking Ray's threads."""
    ray = pytest.importorskip("ray")
    exp = load_experiment(write(tmp_path, BASE))
    run_experiment(exp, tmp_path / "one", workers=1, progress=False)
    ray_tmp = tempfile.mkdtemp(prefix="qr", dir="/tmp")  # short: Ray's socket paths
    context = ray.get_runtime_context
    try:
        run_experiment(
            exp, tmp_path / "ray2", backend="ray", workers=2, progress=False, temp_dir=ray_tmp
        )
        run_experiment(
            exp, tmp_path / "ray1", backend="ray", workers=1, progress=False, temp_dir=ray_tmp
        )
        assert ray.cluster_resources()["CPU"] == 1
        ray.shutdown()
        ray.init(
            num_cpus=1,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
            _temp_dir=ray_tmp,
        )
        theirs = context().get_node_id()
        run_experiment(
            exp, tmp_path / "theirs", backend="ray", workers=2, progress=False, temp_dir=ray_tmp
        )
        assert ray.is_initialized() and context().get_node_id() == theirs
        assert ray.cluster_resources()["CPU"] == 1
        from qgreedyucb.experiments import plot_results
        from qgreedyucb.parallel import _context

        assert _context().get_start_method() == "spawn"
        assert plot_results(tmp_path / "theirs", workers=2)
    finally:
        ray.shutdown()
        shutil.rmtree(ray_tmp, ignore_errors=True)
    for name in ("ray2", "ray1", "theirs"):
        pd.testing.assert_frame_equal(numbers(tmp_path / "one"), numbers(tmp_path / name))


def test_missing_ray_extra_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ValueError, match=r"pip install 'qgreedyucb\[ray\]'"):
        make_backend("ray")
    with pytest.raises(ValueError, match="backend='spark': unknown; allowed: local, ray"):
        make_backend("spark")


def test_bootstrap_known_answers() -> None:
    assert bootstrap_ci([2.0]) == (2.0, 2.0, 2.0)
    assert bootstrap_ci([1.0, 1.0, 1.0]) == (1.0, 1.0, 1.0)
    mean, low, high = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0])
    assert mean == 3.0 and 1.0 <= low < 3.0 < high <= 5.0
    assert paired_ratio_ci([1.0, 1.0], [2.0, 2.0]) == (0.5, 0.5, 0.5)
    value, low, high = paired_ratio_ci([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
    assert value == pytest.approx(0.5) and low == pytest.approx(0.5) and high == pytest.approx(0.5)
    mean_b, low_b, high_b = bootstrap_band(np.array([[0.0, 1.0], [2.0, 1.0]]))
    assert mean_b.tolist() == [1.0, 1.0] and low_b[1] == high_b[1] == 1.0
    assert 0.0 <= low_b[0] <= 1.0 <= high_b[0] <= 2.0


def test_bootstrap_interval_covers_the_mean() -> None:
    rng = np.random.default_rng(0)
    covered = 0
    for _ in range(200):
        _, low, high = bootstrap_ci(rng.normal(size=30), n_resamples=999)
        covered += low <= 0.0 <= high
    assert 0.88 <= covered / 200 <= 0.99


def test_summarize_and_paired_on_hand_made_results() -> None:
    runs = pd.DataFrame(
        {
            "id": ["a0", "a1", "b0", "b1"],
            "system": "S",
            "settings": "{}",
            "algorithm": ["qgreedyucb", "qgreedyucb", "qlearning", "qlearning"],
            "variant": ["qgreedyucb", "qgreedyucb", "qlearning", "qlearning"],
            "group": ["ga", "ga", "gb", "gb"],
            "pairing": "p",
            "seed": [0, 1, 0, 1],
            "steps": 1000,
            "final_average_reward": [-1.0, -3.0, -2.0, -2.0],
            "policy_regret": [0.0, 0.5, 0.0, 0.0],
            "optimal": [True, False, True, True],
            "converged_at": pd.array([100, None, 10, 1000], dtype="Int64"),
            "optimal_gain": -1.0,
        }
    )
    checkpoints = pd.DataFrame(
        {
            "id": ["a0", "a0", "a1", "a1", "b0", "b0", "b1", "b1"],
            "t": [100, 1000] * 4,
            "regret": [1.0, 2.0, 3.0, 4.0, 2.0, 4.0, 6.0, 8.0],
        }
    )
    s = summarize(runs, checkpoints).set_index(["algorithm", "metric", "t"])
    assert s.loc[("qgreedyucb", "final_average_reward", 1000), "mean"] == -2.0
    assert s.loc[("qgreedyucb", "fraction_optimal", 1000), "mean"] == 0.5
    assert s.loc[("qgreedyucb", "converged_at", 1000), "mean"] == 100.0
    assert s.loc[("qgreedyucb", "converged_at", 1000), "n"] == 1
    assert s.loc[("qlearning", "regret", 1000), "mean"] == 6.0
    p = paired_regret(runs, checkpoints).set_index("t")
    assert p.loc[1000, "reduction"] == pytest.approx(1 - 3.0 / 6.0)
    assert p.loc[100, "difference"] == pytest.approx(2.0)
    assert p.loc[1000, "baseline"] == "qlearning"


def test_results_and_plot_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, BASE)
    out = tmp_path / "r"
    assert main(["run", str(path), "--out", str(out), "--no-progress", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["computed"] == 12 and len(report["figures"]) >= 20
    assert (out / "statistics.csv").exists() and (out / "paired_regret.csv").exists()
    assert main(["results", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["runs"]) == 12 and data["problems"] == []
    assert main(["results", str(out)]) == 0
    assert "regret reduction of qgreedyucb" in capsys.readouterr().out
    assert main(["plot", str(out), "--out", str(tmp_path / "figs"), "--json"]) == 0
    figs = json.loads(capsys.readouterr().out)["figures"]
    names = {Path(f).name for f in figs}
    assert "average_reward_B6-M3-C3-a0.4-lam1.png" in names
    assert "sweep_alpha_policy_B6-M3-C3-lam1.svg" in names
    assert all(Path(f).stat().st_size > 1000 for f in figs)


def test_parse_experiment_from_a_table() -> None:
    exp = parse_experiment(
        {
            "system": {"buffer": 6, "batch": 3, "max_tx": 3, "alpha": 0.4},
            "algorithms": [{"name": "arl", "beta": [0.01, 0.1]}],
            "run": {"steps": 1e3, "seeds": 1},
        },
        "inline",
    )
    assert len(exp.runs) == 2 and exp.runs[0].steps == 1000


def test_figures_do_not_depend_on_the_workers(tmp_path: Path) -> None:
    from qgreedyucb.experiments import plot_results

    exp = load_experiment(write(tmp_path, BASE))
    run_experiment(exp, tmp_path / "r", workers=2, progress=False)
    one = plot_results(tmp_path / "r", tmp_path / "one", workers=1)
    two = plot_results(tmp_path / "r", tmp_path / "two", workers=2)
    assert [p.name for p in one] == [p.name for p in two]
    # two alphas: per system its figures, then the alpha sweep's
    assert any(p.name.startswith("sweep_alpha_policy") for p in one)
    assert len({p.name for p in one}) == len(one)
    for a, b in zip(one, two, strict=True):
        if a.suffix == ".png":
            assert a.read_bytes() == b.read_bytes(), a.name


def strict_json(path: Path) -> Any:
    """Parse as strict JSON: bare NaN, Infinity and -Infinity are refused."""

    def refuse(name: str) -> None:
        raise ValueError(f"{path.name}: {name} is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_every_json_file_written_is_strict_json(tmp_path: Path) -> None:
    """A statistic with no value (converged_at when no seed converged) is null, not NaN."""
    from qgreedyucb.io import write_json_atomic

    write_json_atomic(tmp_path / "x.json", {"a": float("nan"), "b": [np.float64("inf"), 1]})
    assert strict_json(tmp_path / "x.json") == {"a": None, "b": [None, 1]}
    path = write(tmp_path, BASE.replace("steps = 20_000", "steps = 50"))
    assert (
        main(["run", str(path), "--out", str(tmp_path / "r"), "--no-progress", "--no-plots"]) == 0
    )
    stats = strict_json(tmp_path / "r" / "statistics.json")["statistics"]
    converged = [row for row in stats if row["metric"] == "converged_at"]
    assert converged and any(row["mean"] is None for row in converged)
    for path in (tmp_path / "r").glob("*.json"):
        strict_json(path)


def _children(pid: int) -> list[int]:
    """The pids whose parent is ``pid`` (from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_workers_die_with_a_killed_parent_and_the_rerun_does_not_wait(tmp_path: Path) -> None:
    """A SIGKILL of the command alone (not its process group): its pool workers end too, so
    nothing holds the folder's lock, and the rerun finishes with the numbers of a whole run."""
    path = write(tmp_path, KILL)
    exp = load_experiment(path)
    out = tmp_path / "killed"
    argv = [sys.executable, "-m", "qgreedyucb", "run", str(path), "--out", str(out)]
    argv += ["--workers", "2", "--no-progress", "--no-plots"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    store = ResultStore(out)
    deadline = time.time() + 120
    workers: list[int] = []
    while time.time() < deadline and (len(store.scan()[0]) < 1 or len(workers) < 2):
        workers = [c for c in _children(proc.pid) if _alive(c)]
        time.sleep(0.05)
    assert len(workers) >= 2, "the pool was seen"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)], "workers outlived their parent"
    rerun = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert "waiting" not in rerun.stderr
    whole = tmp_path / "whole"
    run_experiment(exp, whole, workers=2, progress=False)
    pd.testing.assert_frame_equal(numbers(whole), numbers(out))


def test_equal_settings_written_differently_are_one_run() -> None:
    """1 and 1.0, 3 and 3.0 are one value: one run id, computed once; a TOML float that is a
    whole number is an integer setting's value (window = 1e4)."""
    exp = parse_experiment(
        {
            "system": {"buffer": 6, "batch": 3, "max_tx": 3, "alpha": 0.4},
            "algorithms": [
                {"name": "qgreedyucb", "sigma": [1, 1.0]},
                {"name": "qlearning", "power_budget": [3, 3.0]},
                {"name": "qlearning", "adapt": "window", "window": [1e4, 10_000]},
            ],
            "run": {"steps": 100},
        },
        "t.toml",
    )
    assert len(exp.runs) == 3 and exp.duplicates == 3
    settings = {r.algorithm + str(sorted(r.settings)): r.settings for r in exp.runs}
    assert any(s.get("sigma") == 1.0 and isinstance(s["sigma"], float) for s in settings.values())
    assert any(
        s.get("window") == 10_000 and isinstance(s["window"], int) for s in settings.values()
    )


def _blas_threads(_: int) -> int:
    from threadpoolctl import threadpool_info

    return max(lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas")


def test_pool_workers_use_one_blas_thread() -> None:
    """Two workers on two cores: each BLAS one thread (threaded BLAS of two workers fight)."""
    from threadpoolctl import threadpool_limits

    from qgreedyucb.parallel import map_unordered

    with threadpool_limits(2):
        assert dict(map_unordered(_blas_threads, [0, 1], workers=2)) == {0: 1, 1: 1}


def test_the_warm_step_compiles_one_loop_for_each_choice_of_a_learner() -> None:
    """A run's loop is compiled for its learner's choices (``Settings.code_choices``), so a
    sweep's warm step compiles one loop for each choice it runs, and one only: a setting
    that is not a choice (epsilon) shares the loop; a budget run has its own form."""
    from qgreedyucb.experiments.backends import warm_loops

    exp = parse_experiment(
        {
            "system": {"buffer": 4, "batch": 2, "max_tx": 2, "alpha": 0.4},
            "algorithms": [
                {"name": "qlearning"},
                {"name": "qlearning", "epsilon": 0.2},
                {"name": "qlearning", "ties": "lowest"},
                {"name": "qlearning", "power_budget": 1.0},
                {"name": "qlearning", "power_budget": 1.0, "ties": "lowest"},
            ],
            "run": {"steps": 100},
        },
        "t.toml",
    )
    assert len(exp.runs) == 5
    assert warm_loops(exp.runs, 1) == 3
