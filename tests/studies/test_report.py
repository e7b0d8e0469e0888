"""The reproduction: one tiny run end to end (10^4 steps, 1 seed: every section, figure and
claim is written, the learning claims say there is not enough data, the numbers are the
store's), and claims built from data, not literals. The verdicts themselves are tested on
synthetic evidence in test_claims.py."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from qgreedyucb.cli import main
from qgreedyucb.experiments import load_results, paired_regret
from qgreedyucb.studies import interval_text
from qgreedyucb.studies.paper import PAPER_FILES, build_claims, exact_answers, paper_experiment

# one worker runs this module, so the tiny reproduction (its module fixture) is made once
pytestmark = pytest.mark.xdist_group("tiny_reproduction")

CLAIMS = [
    "Optimal average reward, B=12, M=5, C=5",
    "Optimal average reward, B=10, M=5, C=4",
    "Learned policies overlap policy iteration's (Fig. 3)",
    "Q-greedyUCB's regret is lower than Q-learning's and ARL's",
    'Regret reduced "by up to 12%"',
    "Optimal rate and average cost rise with alpha (Fig. 6)",
]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("repro")
    code = main(
        [
            "reproduce",
            "--out",
            str(out),
            "--steps",
            "1e4",
            "--seeds",
            "1",
            "--no-progress",
            "--json",
        ]
    )
    assert code == 0
    return out, {}


def test_tiny_reproduction_writes_every_figure_and_claim(
    tiny: tuple[Path, dict], capsys: pytest.CaptureFixture[str]
) -> None:
    out, _ = tiny
    report = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    for claim in CLAIMS:
        assert claim in report, claim
    # the run is shorter than 10^6 steps: the "almost flat" claim has nothing to read
    assert "regret is almost flat after" not in report
    for fig in [
        "fig2_tradeoff",
        "average_reward_B12-M5-C5-a0.4-lam1",
        "regret_B12-M5-C5-a0.4-lam1",
        "policy_B12-M5-C5-a0.4-lam1",
        "average_reward_B10-M5-C4-a0.4-lam1-drop",
        "sweep_alpha_policy_B10-M5-C4-lam1",
        "sweep_alpha_reward_qgreedyucb_B10-M5-C4-lam1",
    ]:
        assert (out / "figures" / f"{fig}.png").stat().st_size > 5000, fig
        assert f"figures/{fig}.png" in report
    assert html.count("data:image/png;base64,") >= 10, "figures embedded"
    assert "<table>" in html


def test_too_little_data_gives_no_learning_verdict(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    learning = [c for name, c in claims.items() if "regret" in name or "overlap" in name]
    assert learning and all(c["verdict"] == "not enough data" for c in learning)
    assert claims["Optimal average reward, B=12, M=5, C=5"]["verdict"] == "reproduced"
    assert all("[" not in c["measured"] for c in learning), "one seed: no interval"
    report = (out / "report.md").read_text()
    assert "(custom)" in report and "10,000 steps a run, 1 seeds" in report
    assert "(quick)" not in report


def test_report_numbers_are_the_results_store_numbers(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    claims = json.loads((out / "claims.json").read_text())
    runs, checkpoints = load_results(out / "results")
    paired = paired_regret(runs, checkpoints)
    row = next(
        c
        for c in claims
        if c["claim"].startswith("Q-greedyUCB's regret is lower") and "B12" in c["claim"]
    )
    p = paired[
        (paired["system"] == "B12-M5-C5-a0.4-lam1")
        & (paired["baseline"] == "qlearning")
        & (paired["measure"] == "coupled_regret")
    ]  # the measure this verdict reads
    end = p[p["t"] == p["t"].max()].iloc[0]
    assert f"{100 * end['reduction']:+.1f}%" in row["measured"]
    overlap = next(c for c in claims if c["claim"].startswith("Learned policies overlap"))
    b12 = runs[(runs["system"] == "B12-M5-C5-a0.4-lam1") & (runs["algorithm"] == "qgreedyucb")]
    assert f"qgreedyucb: {b12['optimal'].mean():.0%} optimal" in overlap["measured"]
    assert "-7.645276" in (out / "report.md").read_text()


def test_claims_take_exact_numbers_from_the_solvers(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    runs, checkpoints = load_results(out / "results")
    exact = exact_answers()
    exact["b12"] = dict(exact["b12"], gain=-1.234567)  # what if the solver said otherwise?
    claims = build_claims(exact, runs, checkpoints)
    first = claims[0]
    assert "-1.234567" in first.measured and first.verdict == "not reproduced"
    folder = Path(__file__).parents[2] / "src" / "qgreedyucb" / "studies" / "paper"
    for source in folder.glob("*.py"):
        assert not re.search(r"7\.645|5\.627|7\.370|6\.803", source.read_text()), (
            f"no solver output is written into the report code ({source.name})"
        )


def test_paper_files_ship_with_the_package() -> None:
    for name in PAPER_FILES:
        exp = paper_experiment(name)
        assert exp.runs[0].steps == 10_000_000 and len({r.seed for r in exp.runs}) == 20
    assert (Path(__file__).parents[2] / "paper" / "paper_b12.toml").exists()


def test_report_says_where_qgreedyucb_stands(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    text = (out / "report.md").read_text()
    assert "## Where Q-greedyUCB stands" in text
    rows = json.loads((out / "frontier.json").read_text())["rows"]
    assert {r["learner"] for r in rows} >= {
        "qgreedyucb",
        "certainty",
        "pds",
        "ucrl2",
        "psrl",
        "optimistic_q",
    }
    certainty = next(
        r for r in rows if r["learner"] == "certainty" and r["system"].startswith("B12")
    )
    cell = certainty["R@1e+04"]
    assert interval_text(cell) in text
    assert (out / "figures" / "frontier_B12-M5-C5-a0.4-lam1.png").exists()


def test_report_names_the_arl_variant_closest_to_qlearning(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    claims = json.loads((out / "claims.json").read_text())
    arl = [c for c in claims if c["claim"].startswith("ARL's curves are extremely similar")]
    assert len(arl) == 2  # one per paper system
    for c in arl:
        for variant in ("arl(pin=off)", "arl(rho=greedy)", "arl(rho=mean)", "arl:"):
            assert variant in c["measured"]
        gaps = [float(x) for x in re.findall(r"\(gap ([0-9.]+)\)", c["measured"])]
        assert len(gaps) == 4 and gaps == sorted(gaps)  # the closest variant first
        assert c["verdict"] == "not enough data"  # 1 seed: the claim says so, not a verdict


def test_report_has_the_budget_section(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    text = (out / "report.md").read_text()
    assert "## Learning under a power budget" in text
    rows = json.loads((out / "budget.json").read_text())["rows"]
    assert {(r["power_budget"], r["learner"]) for r in rows} == {
        (E, n) for E in (6.0, 7.0) for n in ("qgreedyucb", "qlearning", "arl", "certainty")
    }
    q6 = next(r for r in rows if r["learner"] == "qgreedyucb" and r["power_budget"] == 6.0)
    assert f"{q6['delay_excess']['mean']:+.2%}" in text  # the table reads the store
    claims = json.loads((out / "claims.json").read_text())
    claim = next(c for c in claims if "under a power budget" in c["claim"])
    assert claim["verdict"] == "not enough data"  # 1 seed
    assert "E=6: delay" in claim["measured"]
    for fig in ("budget_delay_power", "budget_multiplier"):
        assert (out / "figures" / f"{fig}.png").exists()
        assert f"figures/{fig}.png" in text


def test_report_has_the_changing_traffic_section(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    text = (out / "report.md").read_text()
    assert "## Changing traffic" in text
    rows = json.loads((out / "traffic.json").read_text())["rows"]
    assert {(r["learner"], r["adapt"]) for r in rows} == {
        (n, a)
        for n in ("qgreedyucb", "qlearning", "arl", "rlearning", "differential", "certainty")
        for a in ("none", "window", "restart")
    }
    assert all(r["seeds"] == 1 for r in rows)
    phase = int(rows[0]["phases"][0]["steps"])  # cut in proportion to the run's length
    assert f"0.3, 0.5, 0.4 for {phase:.0e} slots each" in text and "3·10⁶" not in text
    claims = json.loads((out / "claims.json").read_text())
    claim = next(c for c in claims if c["claim"] == "Q-greedyUCB adapts to changing traffic")
    assert claim["verdict"] == "not enough data"
    assert "figures/phases_" in text


def test_report_has_the_many_users_section(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    text = (out / "report.md").read_text()
    assert "## Many users" in text
    assert "Verdict: Under a power budget (10 users, 1e+04 slots" in text
    rows = json.loads((out / "manyusers" / "manyusers.json").read_text())["rows"]
    assert {(r["part"], r["algo"]) for r in rows} == {
        ("budget", "qgreedyucb"),
        ("budget", "qlearning"),
        ("budget", "certainty"),
        ("capacity", "certainty"),
        ("capacity", "qgreedyucb"),
    }
    q = next(r for r in rows if r["part"] == "budget" and r["algo"] == "qgreedyucb")
    assert f"{q['delay_excess']['mean']:+.2%}" in text  # the table reads the store
    assert "figures/manyusers_budget_N10.png" in text
    timing = json.loads((out / "timing.json").read_text())["parts"]
    many = next(p for p in timing if p["part"] == "many users")
    assert many["runs"] == 5 and many["bound_seconds"] > 0
    # the reference rule and the capacity's scores are simulated beside the learners' loops
    assert many["simulated_seconds"] > 0
    loop, other = many["loop_seconds"], many["simulated_seconds"]
    assert many["simulated_bound_seconds"] == pytest.approx(
        many["bound_seconds"] * (loop + other) / loop
    )
    assert "with all simulation (s)" in text and "everything but simulation: " in text
