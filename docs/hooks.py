"""MkDocs hooks: the Results pages are the studies' own Markdown, with a line that says which
command made them and when, and their figures; the changelog is the repository's."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

# each Results page: the command that wrote its folder (the folder is the page's own)
MADE_BY = {
    "reproduction/report.md": "qgreedyucb reproduce --quick --out docs/reproduction --force",
    "frontier/frontier.md": "qgreedyucb frontier --full --out docs/frontier",
    "budget/budget.md": "qgreedyucb budget --full --out docs/budget",
    "traffic/traffic.md": "qgreedyucb traffic --full --out docs/traffic",
    "stepsize/stepsize.md": "qgreedyucb stepsize --full --out docs/stepsize",
    "manyusers/manyusers.md": "qgreedyucb manyusers --full --out docs/manyusers",
    **{
        f"tuning/{name}/tune.md": f"qgreedyucb tune {args} --trials 100 --steps 1e7 --seeds 5 "
        f"--out docs/tuning/{name}"
        for name, args in {
            "qgreedyucb-B12": "--algo qgreedyucb -B 12 -M 5 -C 5 --alpha 0.4 --lam 1",
            "qlearning-B12": "--algo qlearning -B 12 -M 5 -C 5 --alpha 0.4 --lam 1",
            "qgreedyucb-B50": "--algo qgreedyucb -B 50 -M 5 -C 8 --alpha 0.5 --lam 1",
        }.items()
    },
}
FIGURES = (".png",)


def _when(path: Path) -> str:
    """The date the page's table was last written: its last commit, else the file's time."""
    try:
        out = subprocess.run(
            ["git", "log", "-1", "--format=%cs", "--", str(path)],
            capture_output=True,
            text=True,
            check=True,
            cwd=path.parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        out = ""
    if out:
        return out
    import datetime

    return datetime.date.fromtimestamp(path.stat().st_mtime).isoformat()


def _size(folder: Path) -> str:
    """Steps and seeds, from the study's JSON where it says them."""
    for name in ("frontier.json", "budget.json", "stepsize.json"):
        if (folder / name).exists():
            data = json.loads((folder / name).read_text())
            if "steps" in data and "seeds" in data:
                return f" ({data['steps']:.0e} steps, {data['seeds']} seeds)"
    return ""


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    src = page.file.src_uri
    if src not in MADE_BY:
        return markdown
    path = Path(page.file.abs_src_path)
    note = (
        f'!!! info "Made by `{MADE_BY[src]}`"\n    Written on {_when(path)}'
        f"{_size(path.parent)}; this page is that command's own Markdown, unedited, and its "
        "figures. Run the command again to regenerate it.\n\n"
    )
    title, _, rest = markdown.partition("\n")
    figures = sorted(p.name for p in path.parent.glob("*") if p.suffix in FIGURES)
    figures += sorted(
        f"figures/{p.name}" for p in (path.parent / "figures").glob("*") if p.suffix in FIGURES
    )
    shown = [f for f in figures if f"]({f})" not in markdown]
    gallery = ""
    if shown:
        gallery = "\n\n## Figures\n\n" + "\n\n".join(f"![{Path(f).stem}]({f})" for f in shown)
    return f"{title}\n\n{note}{rest}{gallery}\n"
