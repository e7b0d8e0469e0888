"""The house rules: one-way imports, settings declared once, plots that take an ax, solver
failures reported alike, and the CI line the README gives."""

from __future__ import annotations

import ast
import math
import re
import subprocess
import sys
import warnings
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from qgreedyucb import QueueSystem, linear_program, plots
from qgreedyucb.errors import QGreedyUCBError, QGreedyUCBWarning
from qgreedyucb.learn import ALGORITHMS
from qgreedyucb.learn.kernel import valid_lists
from qgreedyucb.learn.registry import MODULES, make_settings
from qgreedyucb.learn.rng import seed_streams
from qgreedyucb.solve import lp as lp_module
from qgreedyucb.solve import threshold_policies, tradeoff_curve
from shared import tiny_mdp

ROOT = Path(__file__).parents[1]
PACKAGE = ROOT / "src" / "qgreedyucb"


# --- imports ---------------------------------------------------------------------------------


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_imports(tree: ast.AST) -> list[ast.ImportFrom | ast.Import]:
    """Every import statement, in functions too, except those under ``if TYPE_CHECKING``."""
    found: list[ast.ImportFrom | ast.Import] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            if isinstance(child, ast.Import | ast.ImportFrom):
                found.append(child)
            visit(child)

    visit(tree)
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports, read from the source."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for module, path in files.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for node in _runtime_imports(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = package
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                base = (
                    (f"{base}.{node.module}" if node.module else base)
                    if node.level
                    else (node.module or "")
                )
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names
                ]
            graph[module] |= {t for t in targets if t in files and t != module}
    return graph


def test_the_import_graph_has_no_cycle() -> None:
    graph = import_graph()
    assert "qgreedyucb.solve.pi" in graph and graph["qgreedyucb.cli"], "graph was read"
    state: dict[str, int] = {}
    path: list[str] = []

    def dfs(m: str) -> None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = [*path[path.index(n) :], n]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if n not in state:
                dfs(n)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            dfs(m)


def architecture_ranks() -> dict[str, int]:
    """Module -> its line in docs/architecture.md's layer list (0: the bottom)."""
    text = (Path(__file__).parents[1] / "docs" / "architecture.md").read_text()
    block = text.split("Layers, from the bottom", 1)[1].split("```", 2)[1]
    ranks: dict[str, int] = {}
    rank = -1
    for line in block.splitlines():
        if not line.strip() or line.startswith(" "):
            continue  # a description carried over to the next line
        rank += 1
        names = re.split(r"\s{2,}", line.strip())[0]
        prefix = ""
        for token in (n.strip() for n in names.split(",")):
            if "/" in token:
                prefix, _, token = token.rpartition("/")
                prefix = prefix.replace("/", ".") + "."
            top = token == "qgreedyucb" and not prefix  # the package itself
            name = "qgreedyucb" if top else f"qgreedyucb.{prefix}{token}"
            assert name not in ranks, f"{name} listed twice"
            ranks[name] = rank
    return ranks


def test_modules_import_only_from_their_rank_and_below() -> None:
    graph = import_graph()
    ranks = architecture_ranks()
    missing = sorted(set(graph) - set(ranks))
    assert not missing, f"modules missing from docs/architecture.md: {missing}"
    assert not set(ranks) - set(graph), f"listed but not found: {sorted(set(ranks) - set(graph))}"
    upward = [
        f"{m} (line {ranks[m]}) -> {n} (line {ranks[n]})"
        for m in sorted(graph)
        for n in sorted(graph[m])
        if ranks[n] > ranks[m]
    ]
    assert not upward, "imports against the architecture's ranks: " + "; ".join(upward)


def test_the_rank_check_reads_what_it_should() -> None:
    """The rank test fails where it should: a module above another may not be imported by it."""
    ranks = architecture_ranks()
    assert ranks["qgreedyucb.errors"] == ranks["qgreedyucb.caches"] == 0
    assert ranks["qgreedyucb"] == 1
    assert ranks["qgreedyucb.learn.qgreedyucb"] > ranks["qgreedyucb.learn.common"]
    assert ranks["qgreedyucb.solve.graph"] < ranks["qgreedyucb.system"]
    assert ranks["qgreedyucb.solve.structure"] < ranks["qgreedyucb.solve.tradeoff"]
    assert ranks["qgreedyucb.experiments.aggregate"] < ranks["qgreedyucb.experiments.execute"]
    assert ranks["qgreedyucb.learn.ucrl2"] == ranks["qgreedyucb.learn.qgreedyucb"]
    assert ranks["qgreedyucb.cli"] > ranks["qgreedyucb.studies.paper.reproduce"]


MAX_UNIT_LINES = 60


def test_no_unit_is_longer_than_60_lines_but_the_listed_ones() -> None:
    """Every function in src/ fits 60 lines, but the compiled kernels docs/architecture.md
    lists with their reasons (and only those that still need it are listed)."""
    text = (Path(__file__).parents[1] / "docs" / "architecture.md").read_text()
    listed = text.split("<!-- long units: the test reads this list -->", 1)[1]
    listed = listed.split("<!-- end of long units -->", 1)[0]
    allowed = set(re.findall(r"`([\w/]+\.py::[\w.]+)`", listed))
    long: set[str] = set()
    for path in PACKAGE.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                    child.parent = node  # type: ignore[attr-defined]
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            if node.end_lineno is not None and node.end_lineno - node.lineno + 1 > MAX_UNIT_LINES:
                owner = getattr(node, "parent", None)
                name = f"{owner.name}.{node.name}" if isinstance(owner, ast.ClassDef) else node.name
                long.add(f"{path.relative_to(PACKAGE).as_posix()}::{name}")
    assert long <= allowed, f"units over {MAX_UNIT_LINES} lines: {sorted(long - allowed)}"
    assert allowed <= long, f"listed but short now (drop them): {sorted(allowed - long)}"


def test_plots_and_library_code_import_no_statistics_and_no_pyplot() -> None:
    graph = import_graph()
    assert graph["qgreedyucb.plots"] <= {"qgreedyucb.io"}
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        assert "matplotlib.use(" not in text and "import matplotlib.pyplot" not in text, path
        assert "print(" not in text.replace("print(json.dumps(out))", ""), path


# --- settings --------------------------------------------------------------------------------


def test_kernel_indices_are_the_settings_field_order() -> None:
    for module in MODULES:
        algo = module.ALGORITHM
        names = [f.name for f in fields(algo.settings)]
        for i, name in enumerate(names):
            const = "TIE" if name == "ties" else name.upper()
            if hasattr(module, const):
                assert getattr(module, const) == i, (algo.name, name)
        # distinct values at every numeric position land where the index says
        settings = algo.settings()
        params = settings.to_params()
        for name in names:
            (i,) = algo.settings.index(name)
            value = getattr(settings, name)
            meta = next(f for f in fields(settings) if f.name == name).metadata
            if not meta["kernel"]:
                assert math.isnan(params[i]), (algo.name, name)
                continue
            choices = meta["choices"]
            assert params[i] == (choices.index(value) if choices else value), (algo.name, name)
        with pytest.raises(AttributeError):
            algo.settings.index("no_such_setting")


def test_every_setting_has_help_and_reaches_the_cli() -> None:
    from click.testing import CliRunner

    from qgreedyucb.cli import cli

    text = CliRunner().invoke(cli, ["learn", "--help"], terminal_width=200).output
    for algo in ALGORITHMS.values():
        for f in fields(algo.settings):
            assert f.metadata.get("help"), (algo.name, f.name)
            assert "--" + f.name.replace("_", "-") in text, f.name


def test_environments_take_every_system_key_from_queue_system() -> None:
    from qgreedyucb.env import QueueSchedulingEnv, QueueSchedulingVectorEnv

    params: dict[str, Any] = {
        "buffer": 6,
        "batch": 3,
        "max_tx": 2,
        "alpha": 0.5,
        "lam": 2.0,
        "power": [0.0, 1.0, 3.0],
        "overflow": "drop",
        "drop_penalty": 4.0,
        "channel_gains": [1.0, 0.5],
        "channel_matrix": "0.9,0.1;0.3,0.7",
    }
    general = {
        **params,
        "batch": None,
        "alpha": None,
        "arrivals": "0:0.5,3:0.5;0:0.9,2:0.1",
        "arrival_matrix": [[0.9, 0.1], [0.2, 0.8]],
    }
    assert set(general) == set(QueueSystem.keys())  # a new system key must reach the envs
    for values in (params, general):
        want = QueueSystem(**values)
        assert QueueSchedulingEnv(**values).system == want
        assert QueueSchedulingVectorEnv(2, **values).system == want
        positional = [values.get(k) for k in QueueSystem.keys()]
        assert QueueSchedulingEnv(*positional).system == want
    with pytest.raises(QGreedyUCBError, match="buffr=6: unknown parameter; allowed: buffer"):
        QueueSchedulingEnv(buffr=6)
    with pytest.raises(QGreedyUCBError, match="buffer: given both"):
        QueueSchedulingEnv(6, buffer=6)


def test_renamed_setting_is_still_read_with_a_warning() -> None:
    with pytest.warns(QGreedyUCBWarning, match="'ref_state' is now called 'reference'"):
        s = make_settings("arl", ref_state=3)
    assert s.reference == 3


# --- known answers of every update, several steps, written out by hand -----------------------

STEPS = [(0, 1, -1.0, 1, 1), (1, 0, -2.0, 0, 2), (0, 1, -1.0, 1, 3)]  # (s, a, r, s', t)
PHI, THETA = 0.7, 2.5  # a swap would give 2.5 / (k + 0.7): a different step


def replay(name: str, **settings: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    algo = ALGORITHMS[name]
    valid, n_valid = valid_lists(tiny_mdp().valid)
    Q, table = np.zeros((2, 2)), np.zeros((2, 2))
    counts, scalars = np.zeros((2, 2), dtype=np.int64), np.zeros(4)
    params = algo.params(make_settings(name, phi=PHI, theta=THETA, **settings), 2, 2)
    work = algo.workspace(make_settings(name), tiny_mdp(), np.zeros(2, dtype=np.int64))
    for s, a, r, s_next, t in STEPS:
        algo.update(
            s,
            a,
            0,
            r,
            s_next,
            t,
            Q,
            table,
            counts,
            scalars,
            valid,
            n_valid,
            params,
            work,
            seed_streams(0)[1],
        )
    return Q, table, scalars


def g(k: int) -> float:
    return PHI / (k + THETA)


def test_qgreedyucb_three_steps_by_hand() -> None:
    sigma, delta = 0.5, 0.1

    def bonus(k: int, t: int) -> float:
        return sigma * math.sqrt(math.log(2 * 2 * k * t / delta) / k)

    Q, Qhat, _ = replay("qgreedyucb", sigma=sigma, delta=delta)
    q01 = g(1) * (-1.0 + 0.0 - 0.0 + bonus(1, 1))  # future Q(1,0)=0, offset 0
    q10 = g(1) * (-2.0 + max(0.0, q01) - max(0.0, q01) + bonus(1, 2))
    q01 = (1 - g(2)) * q01 + g(2) * (-1.0 + q10 - max(0.0, q01) + bonus(2, 3))
    assert Q[0, 1] == pytest.approx(q01, rel=1e-14) and Q[1, 0] == pytest.approx(q10, rel=1e-14)
    assert Qhat[1, 0] == min(0.0, Q[1, 0]) and Qhat[0, 0] == 0.0


def test_qlearning_three_steps_by_hand() -> None:
    Q, _, _ = replay("qlearning", reference=1)  # f(Q) = Q(1, 0)
    q01 = g(1) * (-1.0 + 0.0 - 0.0)
    q10 = g(1) * (-2.0 + max(0.0, q01) - 0.0)
    q01 = q01 + g(2) * (-1.0 + q10 - q10 - q01)
    assert Q[0, 1] == pytest.approx(q01, rel=1e-14) and Q[1, 0] == pytest.approx(q10, rel=1e-14)


def test_arl_three_steps_by_hand() -> None:
    beta = 0.3
    Q, _, sc = replay("arl", beta=beta, reference=1, ref_action=0)  # Q(1, 0) pinned
    rho = 0.0
    td = -1.0 - rho + 0.0 - 0.0
    q01, rho = g(1) * td, rho + beta * td
    td = -2.0 - rho + max(0.0, q01) - 0.0  # the pinned pair: rho moves, Q does not
    rho += beta * td
    td = -1.0 - rho + 0.0 - q01
    q01, rho = q01 + g(2) * td, rho + beta * td
    assert Q[0, 1] == pytest.approx(q01, rel=1e-14) and Q[1, 0] == 0.0
    assert sc[0] == pytest.approx(rho, rel=1e-14)


def test_rlearning_three_steps_by_hand() -> None:
    beta = 0.3
    Q, _, sc = replay("rlearning", beta=beta)
    rho = 0.0
    # step 1: (0,1) ties with (0,0) at 0, so it is greedy
    q01 = g(1) * (-1.0 - rho + 0.0 - 0.0)
    rho += beta * (-1.0 - rho + 0.0 - 0.0)
    q10 = g(1) * (-2.0 - rho + 0.0 - 0.0)  # (1,0) is the only action: greedy
    rho += beta * (-2.0 - rho + 0.0 - 0.0)
    # step 3: Q(0,1) < Q(0,0) = 0, not greedy: rho stays
    q01 = q01 + g(2) * (-1.0 - rho + q10 - q01)
    assert Q[0, 1] == pytest.approx(q01, rel=1e-14) and Q[1, 0] == pytest.approx(q10, rel=1e-14)
    assert sc[0] == pytest.approx(rho, rel=1e-14)


def test_differential_three_steps_by_hand() -> None:
    eta = 0.4
    Q, _, sc = replay("differential", eta=eta)
    rbar = 0.0
    td = -1.0 - rbar + 0.0 - 0.0
    q01, rbar = g(1) * td, rbar + eta * g(1) * td
    td = -2.0 - rbar + max(0.0, q01) - 0.0
    q10, rbar = g(1) * td, rbar + eta * g(1) * td
    td = -1.0 - rbar + q10 - q01
    q01, rbar = q01 + g(2) * td, rbar + eta * g(2) * td
    assert Q[0, 1] == pytest.approx(q01, rel=1e-14) and Q[1, 0] == pytest.approx(q10, rel=1e-14)
    assert sc[0] == pytest.approx(rbar, rel=1e-14)


# --- plots take an ax and return it; without one they make a Figure of their own ------------


def _band(n: int = 5) -> tuple[np.ndarray, ...]:
    t = np.logspace(0, 3, n)
    return t, -np.ones(n), -1.1 * np.ones(n), -0.9 * np.ones(n)


PLOTS = [
    lambda ax: plots.curves_plot({"a": _band()}, ax=ax),
    lambda ax: plots.average_reward_plot({"a": _band()}, optimal_gain=-1.0, ax=ax),
    lambda ax: plots.regret_plot({"a": _band()}, loglog=True, ax=ax),
    lambda ax: plots.policy_plot({"a": [0, 1, 1]}, optimal_policy=[0, 1, 2], ax=ax),
    lambda ax: plots.sweep_policy_plot({0.3: [0, 1], 0.4: [0, 2]}, ax=ax),
    lambda ax: plots.sweep_reward_plot({0.3: (*_band(), -1.0)}, ax=ax),
]
# what each of PLOTS must draw: every sequence is the y data of some line
DRAWN: list[list[list[float]]] = [
    [[-1.0] * 5],
    [[-1.0] * 5, [-1.0, -1.0]],
    [[-1.0] * 5],
    [[0, 1, 1], [0, 1, 2]],
    [[0, 1], [0, 2]],
    [[-1.0] * 5],
]


def _has_line(ax: Any, ydata: list[float]) -> bool:
    """Some line draws ``ydata`` (policy plots lift each learner's line by less than 0.1 so
    that equal policies stay apart: that lift is allowed)."""
    return any(
        len(line.get_ydata()) == len(ydata)
        and np.all(np.abs(np.asarray(line.get_ydata(), dtype=float) - ydata) < 0.1)
        for line in ax.lines
    )


@pytest.mark.parametrize(("draw", "drawn"), list(zip(PLOTS, DRAWN, strict=True)))
def test_plot_functions_draw_on_the_given_ax(draw: Any, drawn: list, tmp_path: Path) -> None:
    from matplotlib.figure import Figure

    given = plots.new_axes()
    assert draw(given) is given
    fresh = draw(None)
    assert isinstance(fresh.get_figure(root=True), Figure) and fresh is not given
    for ydata in drawn:  # what is drawn is the data given
        assert _has_line(fresh, ydata), (ydata, [list(line.get_ydata()) for line in fresh.lines])
    paths = plots.save_figure(fresh, tmp_path / "fig.x")
    assert [p.name for p in paths] == ["fig.x.png", "fig.x.svg"]
    assert all(p.stat().st_size > 1000 for p in paths)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "no temporaries"


@pytest.mark.parametrize("draw", PLOTS)
def test_a_figure_is_drawn_once_with_fixed_margins_and_lies_on_its_canvas(
    draw: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The toolkit's figures take the fixed margins (no constrained layout, one draw a
    file) and fit them; their log axes are labelled without mathtext."""
    from matplotlib.figure import Figure

    checks: list[bool] = []
    real = plots.on_canvas
    monkeypatch.setattr(plots, "on_canvas", lambda fig: checks.append(real(fig)) or checks[-1])
    draws: list[str] = []
    real_draw = Figure.draw
    monkeypatch.setattr(
        Figure, "draw", lambda fig, r: draws.append(type(r).__name__) or real_draw(fig, r)
    )
    ax = draw(None)
    ax.set_title("B=12, M=5, C=5, α=0.4, λ=1")
    plots.save_figure(ax, tmp_path / "fig")
    assert checks == [True] and len(draws) == 2  # checked once; one draw for each file
    labels = [t.get_text() for t in (*ax.get_xticklabels(), *ax.get_yticklabels())]
    assert labels and not [t for t in labels if t.startswith("$")]
    assert real(ax.get_figure(root=True))


def test_a_figure_that_does_not_fit_the_margins_is_laid_out_by_its_engine(
    tmp_path: Path,
) -> None:
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    ax = plots.curves_plot({"a": _band()}, ylabel="a long label\non three\nlines" * 3)
    ax.set_yticks([-1.1, -1.0], ["a very long tick label indeed", "another"])
    fig = ax.get_figure(root=True)
    plots.save(ax, tmp_path / "wide.png")
    assert plots.on_canvas(fig)  # constrained layout made room
    assert isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine)  # and is kept
    ax.set_position((0.01, 0.01, 0.98, 0.98))
    assert not plots.on_canvas(fig)  # the check sees what the fixed margins would cut


def test_log_labels_are_written_as_plain_text() -> None:
    assert plots.plain_label(r"$\mathdefault{10^{-3}}$") == "10⁻³"
    assert plots.plain_label(r"$\mathdefault{2\times10^{4}}$") == "2×10⁴"
    assert plots.plain_label(r"$\mathdefault{-10^{2}}$") == "−10²"
    assert plots.plain_label(r"$\mathdefault{0}$") == "0"
    assert plots.plain_label("") == "" and plots.plain_label("$x^2$") == "$x^2$"


def test_the_tradeoff_plot_draws_the_corners_and_the_threshold_policies() -> None:

    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    vertices, points = tradeoff_curve(mdp), threshold_policies(mdp)
    ax = plots.tradeoff_plot(vertices, points, marked=[("here", 1.0, 2.0)])
    lines = {line.get_label(): line for line in ax.lines}
    np.testing.assert_allclose(lines["optimal trade-off"].get_xdata(), [v.power for v in vertices])
    np.testing.assert_allclose(lines["optimal trade-off"].get_ydata(), [v.cost for v in vertices])
    np.testing.assert_allclose(lines["threshold policies"].get_xdata(), [p.power for p in points])
    assert list(lines["here"].get_xydata()[0]) == [1.0, 2.0]


# --- the LP reports failure like PI and RVI, and retries HiGHS methods -----------------------


class _Result:
    def __init__(self, status: int, message: str) -> None:
        self.status, self.message = status, message


def test_lp_retries_the_next_highs_method(monkeypatch: pytest.MonkeyPatch) -> None:
    real = lp_module.linprog
    methods: list[str] = []

    def flaky(*args: object, method: str, **kwargs: object) -> object:
        methods.append(method)
        return (
            _Result(4, "Solve error") if method == "highs" else real(*args, method=method, **kwargs)
        )

    monkeypatch.setattr(lp_module, "linprog", flaky)
    sol = linear_program(QueueSystem(6, 3, 3, 0.4).mdp())
    assert methods == ["highs", "highs-ipm"] and sol.converged
    assert sol.gain == pytest.approx(-3.900885, abs=1e-6)


def test_lp_failure_warns_and_is_answered_by_an_exact_method(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    floor = lp_module.least_power(mdp)
    monkeypatch.setattr(
        lp_module, "linprog", lambda *a, method, **k: _Result(4, f"Solve error ({method})")
    )
    with pytest.warns(
        QGreedyUCBWarning,
        match=r"set aside \(linear program failed: Solve "
        r"error \(highs-ds\)\); answered by policy iteration",
    ):
        sol = linear_program(mdp)
    assert sol.method == "pi" and sol.converged
    assert sol.gain == pytest.approx(-3.900885, abs=1e-6)
    # P1: the least power is an LP too, so only the budget's solve fails here
    real = lp_module._solve
    monkeypatch.undo()
    monkeypatch.setattr(
        lp_module,
        "_solve",
        lambda c, A, b, A_ub=None, b_ub=None: (
            real(c, A, b, A_ub, b_ub) if A_ub is None else _Result(4, "Solve error")
        ),
    )
    with pytest.warns(QGreedyUCBWarning, match="answered by the trade-off curve"):
        p1 = linear_program(mdp, power_budget=floor + 0.5)
    assert p1.method == "tradeoff" and p1.converged
    assert p1.power == pytest.approx(floor + 0.5, rel=1e-12)


def test_pi_and_rvi_non_convergence_warn_with_the_same_type() -> None:
    from qgreedyucb import policy_iteration, relative_value_iteration

    mdp = QueueSystem(12, 5, 5, 0.4).mdp()
    for solver in (policy_iteration, relative_value_iteration):
        with pytest.warns(QGreedyUCBWarning, match="stopped at max_iter=1"):
            assert not solver(mdp, max_iter=1).converged


# --- errors: bad input is QGreedyUCBError, a bug is not --------------------------------------


def test_cli_turns_only_user_errors_into_one_line(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from qgreedyucb import cli

    assert cli.main(["solve", "-B", "6", "-M", "3", "-C", "3", "--alpha", "2"]) == 2
    assert capsys.readouterr().err.startswith("error: alpha=2.0")

    def bug(*args: object, **kwargs: object) -> None:
        raise ValueError("an internal mistake")

    monkeypatch.setattr(sys.modules["qgreedyucb.solve"], "solve", bug)
    assert cli.main(["solve", "-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ValueError: an internal mistake" in err
    assert err.rstrip().endswith(cli.BUG_HINT)
    assert issubclass(QGreedyUCBError, ValueError)


# --- CI runs exactly the README's test line --------------------------------------------------


def test_ci_extracts_and_runs_the_readme_test_line() -> None:
    from test_readme import quick_start

    ci = (ROOT / ".ci" / "run").read_text()
    line = next(x for x in ci.splitlines() if x.startswith("test_line="))
    out = subprocess.run(
        ["bash", "-c", f'{line}\nprintf %s "$test_line"'],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert out == quick_start()[1]
    assert 'eval "$test_line"' in ci.splitlines()[-1]
    assert "set -euo pipefail" in ci and "|| true" not in ci, "a failure is never hidden"


def test_warnings_in_library_code_are_warnings_not_prints() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        from qgreedyucb import policy_iteration

        policy_iteration(QueueSystem(12, 5, 5, 0.4).mdp(), max_iter=1)
    assert [w.category for w in caught] == [QGreedyUCBWarning]


def test_a_latest_cache_keeps_the_answers_used_last_and_is_listed_by_name() -> None:
    from qgreedyucb import caches

    kept = caches.Latest("tests.kept", 2)
    kept.keep("a", 1)
    kept.keep("b", 2)
    assert kept.get("a") == 1  # now the most recently used
    kept.keep("c", 3)
    assert sorted(kept) == ["a", "c"] and kept.get("b", "gone") == "gone"
    assert "tests.kept" in caches.caches()
    caches.clear()
    assert not kept
    unnamed = caches.Latest(None, 1)
    unnamed.keep("x", 0)
    caches.clear()
    assert unnamed == {"x": 0}  # its owner empties it, not caches.clear()
