"""Reliability, class by class: the user's files are theirs, results are never mixed, a
verdict needs evidence, bad input is refused before computing, messages name what was wrong."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from qgreedyucb import QueueSystem, policy_iteration
from qgreedyucb.cli import main
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.experiments import load_experiment, load_results, parse_experiment
from qgreedyucb.experiments.store import ResultStore
from qgreedyucb.mdp import TabularMDP

SMALL = """
[system]
buffer = 6
batch = 3
max_tx = 3
alpha = 0.4
[[algorithms]]
name = "qlearning"
[run]
steps = {steps}
seeds = 2
"""


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def toml(tmp_path: Path, text: str, name: str = "exp.toml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


# --- 1. the output folder: the user's files are the user's ----------------------------------


def test_a_folder_not_made_by_the_toolkit_is_refused_and_left_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = toml(tmp_path, SMALL.format(steps=1000))
    mine = tmp_path / "mine"
    (mine / "figures").mkdir(parents=True)
    for name in ("report.md", "statistics.csv", "figures/fig2_tradeoff.png"):
        (mine / name).write_text("the user's own")
    for argv in (["run", exp, "--out", str(mine)], ["reproduce", "--out", str(mine)]):
        code, _, err = run_cli(capsys, *argv, "--no-progress")
        assert code == 2 and "not made by qgreedyucb" in err and "--force" in err
        assert err.count("\n") == 1
    assert all(
        (mine / n).read_text() == "the user's own"
        for n in ("report.md", "statistics.csv", "figures/fig2_tradeoff.png")
    )
    assert not (mine / "runs").exists()
    code, _, _ = run_cli(
        capsys, "run", exp, "--out", str(mine), "--force", "--no-progress", "--no-plots"
    )
    assert code == 0 and (mine / "manifest.json").exists()
    # now it is ours: a second run needs no --force
    assert run_cli(capsys, "run", exp, "--out", str(mine), "--no-progress", "--no-plots")[0] == 0


def test_only_provably_dead_temporaries_of_ours_are_removed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = toml(tmp_path, SMALL.format(steps=1000))
    out = tmp_path / "r"
    assert run_cli(capsys, "run", exp, "--out", str(out), "--no-progress", "--no-plots")[0] == 0
    runs = out / "runs"
    backup = runs / ".tmp-mybackup"
    backup.mkdir()
    (backup / "precious").write_text("x")
    dead = runs / ".tmp-0123-dead"
    dead.mkdir()
    (dead / ".writer").write_text(
        json.dumps(
            {
                "created_by": "qgreedyucb",
                "pid": 2**22 + 12345,
                "host": os.uname().nodename,
                "token": "ab",
            }
        )
    )
    alive = runs / ".tmp-0123-alive"
    alive.mkdir()
    (alive / ".writer").write_text(
        json.dumps(
            {
                "created_by": "qgreedyucb",
                "pid": os.getpid(),
                "host": os.uname().nodename,
                "token": "cd",
            }
        )
    )
    assert ResultStore(out).clean_temporary() == 1
    assert (backup / "precious").exists() and alive.exists() and not dead.exists()


def test_a_broken_manifest_is_reported_and_kept(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = toml(tmp_path, SMALL.format(steps=1000))
    out = tmp_path / "r"
    out.mkdir()
    (out / "manifest.json").write_text("{not json")
    code, _, err = run_cli(capsys, "run", exp, "--out", str(out), "--no-progress")
    assert code == 2 and "manifest.json: not valid JSON" in err
    assert (out / "manifest.json").read_text() == "{not json"


def test_unusable_output_paths_are_refused_before_computing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = toml(tmp_path, SMALL.format(steps=10**7))  # would take seconds if it ran
    afile = tmp_path / "afile"
    afile.write_text("")
    start = time.perf_counter()
    for argv in (
        ["run", exp, "--out", str(afile / "sub")],
        ["run", exp, "--out", str(afile)],
        ["reproduce", "--out", str(afile / "sub")],
        [
            "tradeoff",
            "-B",
            "6",
            "-M",
            "3",
            "-C",
            "3",
            "--alpha",
            "0.4",
            "--plot",
            str(afile / "fig.png"),
        ],
    ):
        code, _, err = run_cli(capsys, *argv, *(["--no-progress"] if argv[0] != "tradeoff" else []))
        assert code == 2 and str(afile) in err and "Traceback" not in err, argv
        assert err.count("\n") == 1
    assert time.perf_counter() - start < 5, "refused before computing"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_refused_before_computing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = toml(tmp_path, SMALL.format(steps=10**7))
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    code, _, err = run_cli(capsys, "run", exp, "--out", str(ro / "r"), "--no-progress")
    assert code == 2 and "cannot write there" in err


def test_two_runs_on_one_folder_wait_and_skip(tmp_path: Path) -> None:
    exp = toml(tmp_path, SMALL.format(steps=300_000))
    out = tmp_path / "r"
    cmd = [
        sys.executable,
        "-m",
        "qgreedyucb",
        "run",
        exp,
        "--out",
        str(out),
        "--no-progress",
        "--no-plots",
        "--json",
        "--workers",
        "1",
    ]
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [r[1] for r in results]
    computed = sorted(json.loads(r[0])["computed"] for r in results)
    assert computed == [0, 2], "the second waited for the first and found its runs done"
    leftovers = [p.name for p in out.rglob(".*") if ".tmp" in p.name]
    assert leftovers == []


def test_a_folder_another_run_is_starting_in_is_not_someone_elses(tmp_path: Path) -> None:
    # the moment between another process's write probe and its manifest: only our own
    # files are there, and the folder is ours to wait for, not a stranger's
    from qgreedyucb.experiments.store import LOCK, MANIFEST, claim_output
    from qgreedyucb.io import WRITE_PROBE

    out = tmp_path / "r"
    out.mkdir()
    (out / LOCK).touch()
    (out / f"{WRITE_PROBE}abc123").touch()
    (out / ".manifest.k3j9x.tmp.json").touch()  # the manifest it is writing (atomic_path)
    with claim_output(out):
        assert (out / MANIFEST).exists()
    (tmp_path / "theirs").mkdir()
    (tmp_path / "theirs" / "notes.txt").write_text("mine")
    with pytest.raises(QGreedyUCBError, match="not made by qgreedyucb"):
        with claim_output(tmp_path / "theirs"):
            pass
    assert sorted(p.name for p in (tmp_path / "theirs").iterdir()) == ["notes.txt"]


# --- 2. never mix what differs ---------------------------------------------------------------


def test_systems_that_differ_in_power_costs_are_never_averaged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = SMALL.format(steps=2000).replace(
        "alpha = 0.4", "alpha = 0.4\npower = [[0, 1, 4, 9], [0, 2, 4, 6]]"
    )
    out = tmp_path / "r"
    assert (
        run_cli(
            capsys, "run", toml(tmp_path, text), "--out", str(out), "--no-progress", "--no-plots"
        )[0]
        == 0
    )
    summary = pd.read_csv(out / "statistics.csv")
    far = summary[summary["metric"] == "final_average_reward"]
    assert len(far) == 2 and far["n"].tolist() == [2, 2]
    assert far["system"].nunique() == 2, "labels tell them apart"
    assert pd.read_csv(out / "paired_regret.csv").empty


def test_two_lengths_in_one_folder_stay_apart(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    for steps in (10**3, 10**4):
        code, stdout, _ = run_cli(
            capsys,
            "run",
            toml(tmp_path, SMALL.format(steps=steps), f"e{steps}.toml"),
            "--out",
            str(out),
            "--no-progress",
            "--no-plots",
        )
        assert code == 0
        lines = [x for x in stdout.splitlines() if "qlearning" in x and "runs;" not in x]
        assert len(lines) == 1 and f"{steps:.0e}" in lines[0] and "     2  " in lines[0]
    runs, _ = load_results(out)
    from qgreedyucb.experiments import summarize

    s = summarize(runs, load_results(out)[1])
    far = s[s["metric"] == "final_average_reward"]
    assert sorted(far["steps"]) == [1000, 10000] and far["n"].tolist() == [2, 2]
    assert far["variant"].nunique() == 1 and far["group"].nunique() == 2
    assert runs["system"].nunique() == 2, "one label per run length"


def test_a_run_asked_for_twice_is_computed_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = SMALL.format(steps=1000).replace("[run]", '[[algorithms]]\nname = "qlearning"\n[run]')
    exp = load_experiment(toml(tmp_path, text))
    assert len(exp.runs) == 2 and exp.duplicates == 2
    code, out, _ = run_cli(
        capsys,
        "run",
        toml(tmp_path, text),
        "--out",
        str(tmp_path / "r"),
        "--no-progress",
        "--no-plots",
    )
    assert code == 0 and "computed 2" in out and "asked for twice and computed once 2" in out
    assert not list((tmp_path / "r" / "runs").glob(".corrupt-*"))


def test_a_summary_missing_a_key_is_corrupt_and_recomputed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = toml(tmp_path, SMALL.format(steps=1000))
    out = tmp_path / "r"
    assert run_cli(capsys, "run", exp, "--out", str(out), "--no-progress", "--no-plots")[0] == 0
    victim = next((out / "runs").iterdir()) / "summary.json"
    data = json.loads(victim.read_text())
    del data["policy_regret"]
    victim.write_text(json.dumps(data))
    assert ResultStore(out).check(victim.parent.name) == "summary.json lacks policy_regret"
    for argv in (["results", str(out)], ["plot", str(out), "--out", str(tmp_path / "f")]):
        assert run_cli(capsys, *argv)[0] == 0
    code, stdout, err = run_cli(
        capsys, "run", exp, "--out", str(out), "--no-progress", "--no-plots"
    )
    assert code == 0 and "corrupt and redone 1" in stdout and "lacks policy_regret" in err


# --- 3. a verdict needs evidence -------------------------------------------------------------


# --- 4. refuse before computing, within bounds ----------------------------------------------

PAPER6 = ["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4"]


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (["learn", *PAPER6, "--steps", "1e20"], "steps='1e20': allowed: a whole number from 1"),
        (["learn", *PAPER6, "--steps", "1e19"], "steps='1e19'"),
        (
            ["learn", *PAPER6, "--checkpoints-per-decade", "100000000"],
            "checkpoints_per_decade=100000000: must be an integer from 1 to 1000",
        ),
        (["learn", *PAPER6, "--seeds", "0"], "seeds=0"),
        (
            ["solve", "-B", "6", "-M", "3", "-C", "3", "--alpha", "5e-324"],
            "alpha=5e-324: the delay cost q/(alpha M) reaches inf",
        ),
        (["solve", *PAPER6, "--lam", "1e308"], "lam=1e+308: lam * e(C)"),
        (["solve", *PAPER6, "--lam", "1e308", "--method", "lp"], "allowed: lam <="),
        (["tradeoff", *PAPER6, "--limit", "-1"], "-1 is not in the range x>=0"),
        (["tradeoff", *PAPER6, "--points", "--limit", "3"], "--points: this system has 40"),
        (["run", "/nonexistent/file.toml"], "no such file"),
    ],
)
def test_out_of_bounds_input_is_one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], text: str
) -> None:
    code, out, err = run_cli(capsys, *argv, "--no-progress" if argv[0] == "learn" else "--json")
    assert code == 2 and out == "" and text in err, err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_huge_values_in_files_are_refused_with_their_key(tmp_path: Path) -> None:
    for text, key in (
        (SMALL.format(steps="100000000000000000000"), "run.steps"),
        (SMALL.format(steps=1000).replace("seeds = 2", "seeds = 100000000"), "run.seeds"),
        (
            SMALL.format(steps=1000)
            .replace("alpha = 0.4", "alpha = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]")
            .replace("seeds = 2", "seeds = 100000")
            .replace('name = "qlearning"', 'name = "qlearning"\nepsilon = [0.1, 0.2]'),
            "asks for 1,600,000 runs",
        ),
    ):
        start = time.perf_counter()
        with pytest.raises(QGreedyUCBError, match=key):
            load_experiment(toml(tmp_path, text, "big.toml"))
        assert time.perf_counter() - start < 5


def test_large_tradeoff_needs_no_enumeration(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(
        capsys, "tradeoff", "-B", "30", "-M", "3", "-C", "3", "--alpha", "0.4", "--json"
    )
    data = json.loads(out)
    assert code == 0 and data["points"] == [] and data["threshold_policies"] > 2000
    assert data["vertices"][-1]["lam_max"] is None


def test_an_unreachable_ray_address_is_one_line_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], ray_never_started: None
) -> None:
    pytest.importorskip("ray")
    code, _, err = run_cli(
        capsys,
        "run",
        toml(tmp_path, SMALL.format(steps=1000)),
        "--out",
        str(tmp_path / "r"),
        "--backend",
        "ray",
        "--address",
        "127.0.0.1:1",
        "--no-progress",
    )
    assert code == 2 and "address='127.0.0.1:1': no Ray cluster answers there" in err
    assert err.count("\n") == 1


@pytest.fixture
def ray_never_started(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fails the test if ray.init is called: a bad address is refused before Ray is asked."""
    ray = pytest.importorskip("ray")

    def init(*args: object, **kwargs: object) -> None:
        raise AssertionError("ray.init was called")

    monkeypatch.setattr(ray, "init", init)


@pytest.mark.parametrize("server", ["http", "silent"])
def test_an_address_that_answers_but_is_not_ray_is_one_line(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    ray_never_started: None,
    server: str,
) -> None:
    import http.server
    import socket
    import threading

    from qgreedyucb.experiments import backends

    monkeypatch.setattr(backends, "RAY_CONNECT_TIMEOUT", 0.5)
    if server == "http":  # an HTTP/1 server: it answers the preface with an error page

        class Quiet(http.server.BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:  # the server's log is not ours
                pass

        httpd = http.server.HTTPServer(("127.0.0.1", 0), Quiet)
        threading.Thread(target=httpd.serve_forever, daemon=True).start()
        port, stop = httpd.server_address[1], httpd.shutdown
    else:  # accepts and never says a word
        listener = socket.create_server(("127.0.0.1", 0))
        port, stop = listener.getsockname()[1], listener.close
    try:
        code, out, err = run_cli(
            capsys,
            "run",
            toml(tmp_path, SMALL.format(steps=1000)),
            "--out",
            str(tmp_path / "r"),
            "--backend",
            "ray",
            "--address",
            f"127.0.0.1:{port}",
            "--no-progress",
        )
    finally:
        stop()
    assert code == 2 and out == ""
    assert f"address='127.0.0.1:{port}': something answers there, but not a Ray cluster" in err
    assert err.count("\n") == 1


def test_the_printed_least_power_is_accepted(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(capsys, "solve", *PAPER6, "--power-budget", "0.1")
    floor = err.split("allowed: power_budget >= ")[1].split(" ")[0]
    assert code == 2
    code, out, _ = run_cli(capsys, "solve", *PAPER6, "--power-budget", floor, "--json")
    assert code == 0 and json.loads(out)["power"] == pytest.approx(float(floor), rel=1e-8)


# --- 5. the Python API checks what it is given -----------------------------------------------


def _arrays() -> dict[str, object]:
    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    return {
        k: np.array(getattr(mdp, k))
        for k in ("valid", "next_state", "next_prob", "delay", "power", "drops")
    }


@pytest.mark.parametrize(
    ("change", "text"),
    [
        ({"next_prob": lambda p: p * 0.9}, "next_prob[0, 0] sums to 0.9"),
        ({"next_prob": lambda p: np.where(p > 0.5, 1.2, p - 0.2)}, "must be finite and >= 0"),
        ({"start_state": lambda _: 9}, "start_state=9: must be a state, 0..6"),
        ({"delay": lambda d: d * np.nan}, "delay: costs must be finite"),
        ({"power": lambda p: p[:, :2]}, "power: must have shape (7, 4)"),
        ({"next_state": lambda s: s + 10}, "next_state: holds"),
        ({"valid": lambda v: np.zeros_like(v)}, "valid: state 0 has no valid action"),
    ],
)
def test_tabular_mdp_refuses_what_is_not_an_mdp(change: dict[str, object], text: str) -> None:
    arrays = _arrays()
    kwargs: dict[str, object] = dict(arrays)
    for key, f in change.items():
        kwargs[key] = f(arrays.get(key))  # type: ignore[operator]
    with pytest.raises(QGreedyUCBError) as info:
        TabularMDP(**kwargs)  # type: ignore[arg-type]
    assert text in str(info.value) and "\n" not in str(info.value)


def test_solvers_check_the_reference_state() -> None:
    with pytest.raises(QGreedyUCBError, match=r"reference=99: must be a state, 0..6"):
        policy_iteration(QueueSystem(6, 3, 3, 0.4).mdp(), reference=99)


# --- 6. messages -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (["solve", *PAPER6, "--power", "0,1,4"], "power=[0.0, 1.0, 4.0]: needs max_tx + 1 = 4"),
        (
            ["tradeoff", *PAPER6, "--plot", "figure"],
            "the file name has no extension; allowed: .png",
        ),
        (["tradeoff", *PAPER6, "--plot", "figure.xyz"], "unknown figure format 'xyz'"),
        (["sovle"], "(see 'qgreedyucb --help')"),
        (["solve", "--bogus"], "(see 'qgreedyucb solve --help')"),
    ],
)
def test_messages_name_what_was_wrong(
    capsys: pytest.CaptureFixture[str], argv: list[str], text: str
) -> None:
    code, _, err = run_cli(capsys, *argv)
    assert code == 2 and text in err and "np.float64" not in err, err
    assert "qgreedyucb qgreedyucb" not in err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            SMALL.format(steps=100).replace("alpha = 0.4", 'alpha = 0.4\npower = "c^2"'),
            "system.power: must be a list of C+1 numbers",
        ),
        (
            SMALL.format(steps=100).replace('name = "qlearning"', 'name = "arl"\nref_action = 3'),
            "algorithms[0].ref_action: must be a valid action of state 0",
        ),
    ],
)
def test_file_errors_name_the_key_path(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(QGreedyUCBError) as info:
        load_experiment(toml(tmp_path, text))
    assert str(info.value).startswith(str(tmp_path)) and message in str(info.value)


def test_non_utf8_file_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(SMALL.format(steps=100).encode() + "# caf\xe9\n".encode("latin-1"))
    with pytest.raises(QGreedyUCBError, match=r"latin1.toml: not UTF-8 text"):
        load_experiment(path)


def test_rvi_non_convergence_is_warned_once_in_one_line(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from qgreedyucb.solve import rvi

    real = rvi.relative_value_iteration
    monkeypatch.setattr(
        sys.modules["qgreedyucb.solve.solve"],
        "relative_value_iteration",
        lambda mdp: real(mdp, max_iter=2),
    )
    code, _, err = run_cli(capsys, "solve", *PAPER6, "--method", "rvi")
    assert code == 0 and err.count("stopped at max_iter=2") == 1 and err.count("\n") == 1
    assert err.startswith("warning: relative value iteration")


def test_plot_on_an_empty_folder_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run_cli(capsys, "plot", str(tmp_path))
    assert code == 2 and out == "" and "nothing to plot" in err


def test_parse_experiment_counts_duplicates() -> None:
    data = {
        "system": {"buffer": 6, "batch": 3, "max_tx": 3, "alpha": 0.4},
        "algorithms": [{"name": "qlearning", "epsilon": [0.1, 0.1]}],
        "run": {"steps": 10, "seeds": 3},
    }
    exp = parse_experiment(data)
    assert len(exp.runs) == 3 and exp.duplicates == 3


# --- 7. Gymnasium ----------------------------------------------------------------------------


def test_action_masks_through_wrappers_and_sb3_contrib() -> None:
    import gymnasium as gym

    env = gym.make("qgreedyucb/QueueScheduling-v0", buffer=6, batch=3, max_tx=3, alpha=0.4)
    env.reset(seed=0)
    expected = np.array([True, False, False, False])
    assert np.array_equal(env.unwrapped.action_masks(), expected)
    assert np.array_equal(env.get_wrapper_attr("action_masks")(), expected)
    pytest.importorskip("sb3_contrib")
    from sb3_contrib.common.maskable.utils import get_action_masks
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec = DummyVecEnv(
        [lambda: gym.make("qgreedyucb/QueueScheduling-v0", buffer=6, batch=3, max_tx=3, alpha=0.4)]
    )
    vec.reset()
    assert np.array_equal(get_action_masks(vec), expected[None, :])


def test_reset_options_are_documented_ones_only() -> None:
    from qgreedyucb import QueueSchedulingEnv, QueueSchedulingVectorEnv

    env = QueueSchedulingEnv(6, 3, 3, 0.4)
    obs, info = env.reset(seed=1, options={"queue": 4})
    assert obs == 4 and info["action_mask"].tolist() == [0, 1, 1, 1]
    for options, text in (
        ({"qeue": 2}, "unknown key 'qeue'; allowed: queue"),
        ({"queue": 7}, "options['queue']=7: must be a queue length"),
        ({"queue": 1.5}, "integer in 0..6"),
        ("queue", "must be a dict"),
    ):
        with pytest.raises(QGreedyUCBError, match=text.replace("[", r"\[").replace("]", r"\]")):
            env.reset(options=options)  # type: ignore[arg-type]
    venv = QueueSchedulingVectorEnv(3, 6, 3, 3, 0.4)
    obs, _ = venv.reset(options={"queue": np.array([0, 3, 6])})
    assert obs.tolist() == [0, 3, 6]


def test_vector_autoreset_steps_play_no_slot() -> None:
    from qgreedyucb import QueueSchedulingVectorEnv

    venv = QueueSchedulingVectorEnv(2, 6, 3, 3, 0.4, max_episode_steps=2)
    venv.reset(seed=0)
    for _ in range(2):
        _, _, _, truncated, info = venv.step(np.array([0, 0]))
    assert truncated.all() and not info["autoreset"].any() and info["_delay"].all()
    _, reward, _, _, info = venv.step(np.array([0, 0]))
    assert info["autoreset"].all() and reward.tolist() == [0.0, 0.0]
    assert not info["_delay"].any() and np.isnan(info["delay"]).all()
    assert info["action_taken"].tolist() == [-1, -1]
    with pytest.raises(QGreedyUCBError, match=r"actions\[1\]=9; need 2 integers in 0..3"):
        venv.step(np.array([0, 9]))


# --- 8. figures that are true ------------------------------------------------------------------


def test_throughput_leaves_compilation_out(monkeypatch: pytest.MonkeyPatch) -> None:
    from qgreedyucb.learn import Run, runner

    events: list[object] = []
    real = runner.make_advance

    def recording(act: object, update: object, *rest: object, **kw: object) -> object:
        loop = real(act, update, *rest, **kw)

        def wrapped(n: int, *args: object) -> object:
            events.append(("loop", n))
            return loop(n, *args)

        return wrapped

    clock = iter(range(1000))
    monkeypatch.setattr(runner, "make_advance", recording)
    monkeypatch.setattr(
        runner.time, "perf_counter", lambda: events.append("clock") or float(next(clock))
    )
    r = Run(QueueSystem(6, 3, 3, 0.4).mdp(), "qlearning", steps=100).advance()
    assert events[:4] == [("loop", 0), "clock", ("loop", 1), "clock"]
    assert ("loop", 0) not in events[1:]
    assert r.state["t"] == 100
