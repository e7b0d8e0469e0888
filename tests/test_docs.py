"""The documentation: every public name has a docstring with a one-line summary, the tutorial
is committed without outputs, and every page the README links to exists."""

from __future__ import annotations

import importlib
import inspect
import json
import pkgutil
import re
from pathlib import Path

import qgreedyucb

ROOT = Path(__file__).parents[1]


def _public_modules() -> list[str]:
    names = ["qgreedyucb"]
    for info in pkgutil.walk_packages(qgreedyucb.__path__, "qgreedyucb."):
        if not any(part.startswith("_") for part in info.name.split(".")[1:]):
            names.append(info.name)
    return names


def _summary(obj: object) -> bool:
    doc = inspect.getdoc(obj)  # inherited from the base class's method where overridden
    return bool(doc and doc.strip().splitlines()[0].strip())


def _undocumented(module_name: str) -> list[str]:
    module = importlib.import_module(module_name)
    missing = [] if _summary(module) else [module_name]
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module_name:
            continue
        if not (inspect.isclass(obj) or inspect.isfunction(obj) or hasattr(obj, "py_func")):
            continue
        if not _summary(obj):
            missing.append(f"{module_name}.{name}")
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if (inspect.isfunction(member) or isinstance(member, property)) and not _summary(
                    getattr(obj, attr)
                ):
                    missing.append(f"{module_name}.{name}.{attr}")
    return missing


def test_every_public_name_has_a_one_line_summary() -> None:
    missing = [name for module in _public_modules() for name in _undocumented(module)]
    assert not missing, f"{len(missing)} public names without a docstring: {missing}"


def test_the_tutorial_is_committed_without_outputs() -> None:
    notebook = json.loads((ROOT / "docs" / "tutorial.ipynb").read_text())
    code = [c for c in notebook["cells"] if c["cell_type"] == "code"]
    assert code and all(not c.get("outputs") and c.get("execution_count") is None for c in code)
    assert notebook["metadata"]["kernelspec"]["name"] == "python3"


def test_the_readme_is_the_front_door() -> None:
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) < 200
    links = re.findall(r"\]\(((?:docs/)[^)#]+)\)", readme)
    assert all((ROOT / link).exists() for link in links), links
    pages = {p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").rglob("*.md")}
    pages |= {"docs/tutorial.ipynb"}
    pages -= {"docs/changelog.md", "docs/reproduction/budget.md", "docs/reproduction/frontier.md"}
    pages -= {"docs/reproduction/traffic.md", "docs/reproduction/stepsize.md"}
    pages -= {"docs/reproduction/manyusers/manyusers.md"}  # the reproduction's own table
    unlinked = sorted(p for p in pages if p not in links)
    assert not unlinked, f"pages the README does not link to: {unlinked}"


def test_every_public_module_has_one_place_in_the_api_reference() -> None:
    blocks = [
        line.split()[1]
        for page in sorted((ROOT / "docs" / "reference").glob("*.md"))
        for line in page.read_text().splitlines()
        if line.startswith("::: ") and line.split()[1].startswith("qgreedyucb")
    ]
    assert len(blocks) == len(set(blocks)), "a module documented twice"
    missing = sorted(set(_public_modules()) - set(blocks))
    assert not missing, f"public modules missing from docs/reference/: {missing}"


def test_the_example_experiment_files_load() -> None:
    from qgreedyucb.experiments import parse_experiment
    from qgreedyucb.experiments.spec import read_experiment_file
    from qgreedyucb.users.sweep import is_users_file, parse_users_experiment

    files = [*sorted((ROOT / "examples").glob("*.toml")), ROOT / "benchmarks/users_table.toml"]
    assert len(files) > 2
    for path in files:
        data = read_experiment_file(path)
        parse = parse_users_experiment if is_users_file(data) else parse_experiment
        assert parse(data, str(path)).runs
