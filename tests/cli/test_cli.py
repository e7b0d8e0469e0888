"""Command-line smoke tests: readable output, --json, one-line errors with exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from qgreedyucb.cli import main


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


PAPER = ["-B", "12", "-M", "5", "-C", "5", "--alpha", "0.4", "--lam", "1"]


@pytest.mark.parametrize("method", ["pi", "rvi", "lp"])
def test_solve_json(capsys: pytest.CaptureFixture[str], method: str) -> None:
    code, out, _ = run(capsys, "solve", *PAPER, "--method", method, "--json")
    assert code == 0
    data = json.loads(out)
    assert data["gain"] == pytest.approx(-7.645276, abs=1e-6)
    assert data["greedy"] == [0, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 5]
    assert len(data["policy"]) == 13 and len(data["policy"][0]) == 6
    assert data["method"] == method and data["multiplier"] is None
    assert {"delay", "power"} <= set(data)


def test_solve_readable_table(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(
        capsys, "solve", "--buffer", "6", "--batch", "3", "--max-tx", "3", "--alpha", "0.4"
    )
    assert code == 0
    assert "gain  -3.900885" in out
    assert "  q  send  prob" in out


def test_solve_power_budget(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(
        capsys,
        "solve",
        "-B",
        "6",
        "-M",
        "3",
        "-C",
        "3",
        "--alpha",
        "0.4",
        "--power-budget",
        "2.5",
        "--json",
    )
    data = json.loads(out)
    assert code == 0 and data["method"] == "lp"
    assert data["power"] == pytest.approx(2.5)
    assert data["multiplier"] == pytest.approx(0.694444, abs=1e-6)


def test_tradeoff_json_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "fig2.png"
    code, out, _ = run(
        capsys,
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
        str(png),
        "--json",
    )
    assert code == 0
    data = json.loads(out)
    assert len(data["points"]) == 40
    assert data["vertices"][0]["lam_min"] == 0 and data["vertices"][-1]["lam_max"] is None
    assert {"power", "delay", "policy", "lam_min", "lam_max"} <= set(data["vertices"][0])
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (["-B", "0", "-M", "3", "-C", "3", "--alpha", "0.4"], "buffer=0"),
        (["-B", "6", "-M", "0", "-C", "3", "--alpha", "0.4"], "batch=0"),
        (["-B", "6", "-M", "3", "-C", "0", "--alpha", "0.4"], "max_tx=0"),
        (["-B", "3", "-M", "3", "-C", "3", "--alpha", "0.4"], "batch=3"),
        (["-B", "6", "-M", "3", "-C", "3", "--alpha", "0"], "alpha=0.0"),
        (["-B", "6", "-M", "3", "-C", "3", "--alpha", "nan"], "alpha=nan"),
        (["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4", "--lam", "-2"], "lam=-2.0"),
        (["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4", "--lam", "inf"], "lam=inf"),
        (["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4", "--overflow", "x"], "overflow"),
        (["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4", "--power", "0,3,4,5"], "convex"),
        (["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4", "--power", "0,a"], "--power"),
        (
            ["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4", "--power-budget", "-1"],
            "power_budget=-1.0",
        ),
        (
            ["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4", "--power-budget", "1"],
            "least achievable average power",
        ),
        (["-B", "10", "-M", "5", "-C", "4", "--alpha", "0.4"], "overflow='drop'"),
        (["-B", "six", "-M", "3", "-C", "3", "--alpha", "0.4"], "'six' is not a whole number"),
    ],
)
def test_bad_input_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], text: str
) -> None:
    code, out, err = run(capsys, "solve", *argv)
    assert code == 2
    assert out == ""
    assert text in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_help_and_version(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    import click

    from qgreedyucb.cli import COMMANDS, cli

    code, out, _ = run(capsys, "--help")
    assert code == 0
    listed = out.split("Commands:")[1]
    ctx = click.Context(cli)
    for name, (_, _, short) in COMMANDS.items():
        command = cli.get_command(ctx, name)
        assert command is not None and command.name == name
        # the group's static line is the command's own short help
        assert short == command.get_short_help_str(limit=60), name
        assert f"{name}  " in listed and short in listed, name
        code, out, _ = run(capsys, name, "--help")
        assert code == 0 and out.startswith(f"Usage: qgreedyucb {name} "), name
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.strip() == f"qgreedyucb, version {version('qgreedyucb')}"


def test_help_imports_no_solver_learner_or_plotting_code() -> None:
    """``--help`` and ``--version`` load only click and the group (measured: 0.15 s)."""
    code = (
        "import sys; from qgreedyucb.cli import main; assert main(['--help']) == 0; "
        "heavy = {'numpy', 'numba', 'scipy', 'gymnasium', 'matplotlib', 'pandas'}; "
        "print(sorted(heavy & set(sys.modules)))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_python_dash_m_is_the_command_line() -> None:
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "qgreedyucb",
            "solve",
            "-B",
            "4",
            "-M",
            "1",
            "-C",
            "1",
            "--alpha",
            "0.5",
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(done.stdout)["system"]["buffer"] == 4


@pytest.mark.parametrize(
    ("system", "gain"),
    [
        (["-B", "7", "-M", "2", "-C", "2", "--alpha", "1"], "-5.000000"),  # never shrinks
        (["-B", "12", "-C", "5", "--arrivals", "5:1"], "-26.000000"),  # as a batch law
    ],
)
@pytest.mark.parametrize("extra", [[], ["--json"], ["--method", "lp"], ["--method", "rvi"]])
def test_solve_answers_on_systems_that_are_not_communicating(
    capsys: pytest.CaptureFixture[str], system: list[str], gain: str, extra: list[str]
) -> None:
    """A deterministic full batch every slot: the answer and its structure (of this policy
    only: with no single bias the optimal action sets are not known, and it says so)."""
    code, out, err = run(capsys, "solve", *system, *extra)
    assert code == 0, err
    if "--json" in extra:
        structure = json.loads(out)["structure"]["monotone_in_queue"]
        assert structure["some_optimal_policy"] is None and "not communicating" in structure["note"]
    else:
        assert f"gain  {gain}" in out and "some optimal policy unknown" in out


def test_a_reducible_channel_is_refused_as_a_reducible_arrival_chain_is(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, err = run(
        capsys,
        "solve",
        "-B",
        "12",
        "-M",
        "5",
        "-C",
        "5",
        "--alpha",
        "0.4",
        "--channel-gains",
        "1,0.5",
        "--channel-matrix",
        "1,0;0,1",
    )
    assert code == 2 and out == ""
    assert err.startswith("error: channel_matrix='1,0;0,1': its chain has 2 closed classes")
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    "argv",
    [
        ["--adapt", "window", "--window", "1e4"],
        ["--adapt", "restart", "--detector-warmup", "1e4"],
        ["--seeds", "2e0", "--checkpoints-per-decade", "1e1"],
        ["--workers", "1_0"],
    ],
)
def test_integer_options_take_the_forms_steps_takes(
    capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    code, out, err = run(
        capsys,
        "learn",
        "-B",
        "1.2e1",
        "-M",
        "5",
        "-C",
        "5",
        "--alpha",
        "0.4",
        "--steps",
        "2e3",
        *argv,
        "--no-progress",
        "--json",
    )
    assert code == 0, err
    assert json.loads(out)["system"]["buffer"] == 12


def test_an_integer_option_refuses_a_fraction_by_name(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "learn", *B6_ARGS, "--adapt", "window", "--window", "1.5")
    assert code == 2 and "'--window': '1.5' is not a whole number" in err


B6_ARGS = ["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4"]


@pytest.mark.parametrize(
    ("out", "says"),
    [
        ("", "out='': an empty path; give a folder"),
        ("LOOP", "a symlink loop; give a folder"),
        ("x" * 300, "a file name is too long"),
    ],
)
def test_an_unusable_out_folder_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], out: str, says: str
) -> None:
    if out == "LOOP":
        (tmp_path / "a").symlink_to(tmp_path / "b")
        (tmp_path / "b").symlink_to(tmp_path / "a")
        out = str(tmp_path / "a")
    elif out:
        out = str(tmp_path / out)
    experiment = tmp_path / "e.toml"
    experiment.write_text(
        "[system]\nbuffer = 6\nbatch = 3\nmax_tx = 3\nalpha = 0.4\n[[algorithms]]\n"
        'name = "qlearning"\n[run]\nsteps = 100\n'
    )
    for argv in (["run", str(experiment)], ["frontier", "--steps", "10", "--seeds", "1"]):
        code, stdout, err = run(capsys, *argv, "--out", out, "--no-progress")
        assert code == 2 and stdout == "", err
        assert says in err and err.count("\n") == 1
    assert not list(Path.cwd().glob("runs")), "nothing written into the current folder"


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (
            ["solve", "-B", "99999999999999999999", "-M", "5", "-C", "5", "--alpha", "0.4"],
            "error: buffer=99999999999999999999: the delay cost q/mu reaches 5e+19",
        ),
        (["solve", "-B", "12", "-M", "5", "-C", "5", "--alpha", "5e-324"], "error: alpha=5e-324"),
        (
            ["learn", "-B", "12", "-M", "5", "-C", "5", "--alpha-schedule", "0.3:6e11,0.5:6e11"],
            "error: --alpha-schedule: its phases sum to 1.2e+12 steps; allowed: at most 1e+12",
        ),
    ],
)
def test_a_refusal_names_the_value_at_fault(
    capsys: pytest.CaptureFixture[str], argv: list[str], text: str
) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == "" and err.startswith(text), err


def test_an_experiment_file_names_the_value_at_fault_whole() -> None:
    from qgreedyucb.errors import QGreedyUCBError
    from qgreedyucb.experiments import parse_experiment

    system = {"buffer": 6, "batch": 3, "max_tx": 3, "alpha": 0.4}
    cases = [
        (
            {"buffer": 6, "max_tx": 3, "arrivals": {"0": 0.6, "3": 0.5}},
            {"name": "qlearning"},
            "t.toml: system: arrivals={'0': 0.6, '3': 0.5}: probabilities sum to 1.1",
        ),
        (
            system,
            {"name": "pds", "power_budget": 6},
            "t.toml: algorithms[0].power_budget: pds has no constrained form",
        ),
        (system, {"name": "qgreedyucb", "sigma": -1}, "t.toml: algorithms[0].sigma: must be a"),
    ]
    for table, algorithm, text in cases:
        data = {"system": table, "algorithms": [algorithm], "run": {"steps": 100}}
        with pytest.raises(QGreedyUCBError) as caught:
            parse_experiment(data, "t.toml")
        assert str(caught.value).startswith(text), str(caught.value)


QUEUE = ["-B", "12", "-M", "5", "-C", "5"]
BUDGET = [*QUEUE, "--alpha", "0.4", "--power-budget", "6", "--steps", "1e3"]


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (["learn", *BUDGET, "--multiplier-rule", "pid", "--v", "100"], "v=100.0: has an effect "),
        (["learn", *BUDGET, "--multiplier-rule", "queue", "--kp", "0.5"], "kp=0.5: has an effect "),
        (["learn", *BUDGET, "--multiplier-rule", "dual", "--v", "9"], "only with multiplier_rule="),
        (
            ["learn", *BUDGET, "--algo", "certainty", "--multiplier-rule", "queue"],
            "multiplier_rule=",
        ),
        (["learn", *BUDGET, "--algo", "certainty", "--kp", "0.5"], "kp=0.5: has no effect under"),
        (["learn", *BUDGET, "--algo", "certainty", "--tol", "1e-6"], "tol=1e-06: has no effect"),
        (["learn", *BUDGET, "--lam", "5"], "lam=5.0: has no effect under a power budget"),
        (
            ["learn", *QUEUE, "--alpha-schedule", "0.4:1e4:6,0.4:1e4:7", "--power-budget", "6"],
            "--power-budget=6: has no effect, the --alpha-schedule's phases carry their own",
        ),
        (
            ["learn", *QUEUE, "--alpha", "0.4", "--adapt", "window", "--detector-shift", "0.2"],
            "detector_shift=0.2: has an effect only with adapt='restart', and adapt is 'window'",
        ),
        (
            ["learn", *QUEUE, "--alpha", "0.4", "--adapt", "restart", "--window", "5"],
            "window=5: has an effect only with adapt='window'",
        ),
        (["learn", *QUEUE, "--alpha", "0.4", "--adapt", "none", "--window", "5"], "window=5: an"),
        (
            ["learn", *QUEUE, "--alpha", "0.4", "--algo", "arl", "--pin=off", "--reference=3"],
            "reference=3: has an effect only with pin='on'",
        ),
        (
            ["learn", *QUEUE, "--alpha", "0.4", "--algo", "certainty", "--moved", "0.2"],
            "moved=0.2: has an effect only with schedule='moved'",
        ),
        (
            ["learn", *QUEUE, "--alpha", "0.4", "--algo", "certainty", "--delta", "0.2"],
            "delta=0.2: has an effect only with optimism='pessimistic' or optimism='optimistic'",
        ),
        (["solve", *QUEUE, "--alpha", "0.4", "--lam", "5", "--power-budget", "6"], "lam=5.0: has"),
        (["tradeoff", *QUEUE, "--alpha", "0.4", "--lam", "5"], "lam=5.0: has no effect on the"),
        (["frontier", "--quick", "--full"], "--quick and --full: give one of them"),
        (["reproduce", "--quick", "--full"], "--quick and --full: give one of them"),
        (["budget", "--quick", "--full"], "--quick and --full: give one of them"),
    ],
)
def test_a_setting_that_has_no_effect_is_refused_by_name(
    capsys: pytest.CaptureFixture[str], argv: list[str], text: str
) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == "", err
    assert err.startswith("error: ") and text in err and err.count("\n") == 1, err


def test_a_setting_at_its_default_is_taken_anywhere(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(
        capsys, "learn", *BUDGET, "--multiplier-rule", "queue", "--kp", "0.05", "--lam", "1"
    )
    assert code == 0, err


def test_per_phase_budgets_are_reported_per_phase(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["learn", *QUEUE, "--alpha-schedule", "0.4:1e4:6,0.4:1e4:7", "--no-progress"]
    code, out, _ = run(capsys, *argv, "--json")
    assert code == 0
    data = json.loads(out)
    # no top-level figure of one phase: the targets are per phase, the measures per run and phase
    assert not {"power_budget", "optimal_delay", "optimal_multiplier", "optimal_gain"} & set(data)
    assert "power_budget" not in data["budget"] and "optimal_delay" not in data["budget"]
    assert [p["power_budget"] for p in data["phases"]] == [6.0, 7.0]
    best = [p["optimal_delay"] for p in data["phases"]]
    assert best == pytest.approx([1.746969, 1.403151], abs=1e-6)
    assert "delay" not in data["phases"][0]
    run_ = data["runs"][0]
    assert not {"power_budget", "optimal_delay", "delay", "power", "delay_excess"} & set(run_)
    for phase, E, d in zip(run_["phases"], (6.0, 7.0), best, strict=True):
        assert phase["power_budget"] == E and phase["optimal_delay"] == pytest.approx(d)
        assert phase["delay_excess"] == pytest.approx(phase["delay"] / d - 1)
        assert phase["power_excess"] == pytest.approx(phase["power"] / E - 1)
    code, out, _ = run(capsys, *argv)
    assert code == 0
    lines = out.splitlines()
    assert "B12-M5-C5-a0.4-0.4-E6-7" in lines[0] and "E=6" not in out
    assert lines[2].split()[:4] == ["1", "0.4", "6", "1.746969"]
    assert lines[3].split()[:4] == ["2", "0.4", "7", "1.403151"]
    second = next(line for line in lines if line.split()[:2] == ["2", "0"]).split()
    measured = run_["phases"][1]
    assert float(second[2]) == pytest.approx(measured["delay"], abs=1e-5)
    assert second[4] == f"{measured['delay_excess']:+.4%}"
