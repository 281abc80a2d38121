"""Shared pieces of the paper experiments: results, claims, tables, figure helpers, the example runner.

Every experiment module (:mod:`.reaching`, :mod:`.curves`, :mod:`.pushing`, :mod:`.writing`)
exposes ``run(out_dir="out", data_dir=None, *, figure=True, verbose=True) -> ExperimentResult``.
The examples in ``examples/`` and :func:`tlfsd_torch.paper.run_all` only call these.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .data import find_data_dir

__all__ = [
    "Claim",
    "ExperimentResult",
    "DataMissing",
    "resolve_data_dir",
    "data_dir_env",
    "format_table",
    "markdown_table",
    "mark_constraints",
    "new_figure",
    "save_figure",
    "run_example",
    "to_np",
]


class DataMissing(FileNotFoundError):
    """The paper's demonstration sets (``../shared/data`` or ``$TLFSD_DATA``) are not on this machine."""


@dataclass
class Claim:
    """One claim about the paper's experiments, checked on the data.

    Attributes
    ----------
    text : str
        The claim, in the paper's words or as this project states it.
    holds : bool
        Whether our measurement supports it.
    detail : str
        The numbers behind the verdict, and the reason where it does not hold.
    """

    text: str
    holds: bool
    detail: str

    @property
    def verdict(self) -> str:
        return "holds" if self.holds else "does not hold"


@dataclass
class ExperimentResult:
    """What one paper experiment measured.

    Attributes
    ----------
    name : str
        Data set name (``writing_2d``, ...).
    title : str
        Paper figure / table and a one-line description.
    headers : list of str
    rows : list of list
        The printed table (numbers as floats, text as str).
    claims : list of Claim
    values : dict
        Raw measurements for tests and the report (floats, arrays, bools).
    notes : list of str
        Settings and caveats, printed under the table.
    figure : Path or None
        The PNG written (None with ``figure=False``).
    seconds : float
        Wall time of the experiment (fits, reproductions, metrics, figure).
    """

    name: str
    title: str
    headers: list[str]
    rows: list[list[Any]]
    claims: list[Claim] = field(default_factory=list)
    values: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    figure: Path | None = None
    seconds: float = 0.0

    @property
    def all_hold(self) -> bool:
        return all(c.holds for c in self.claims)

    def text(self) -> str:
        """Console report: title, table, notes, claims."""
        lines = [self.title, format_table(self.headers, self.rows)]
        lines += [f"  note: {n}" for n in self.notes]
        for c in self.claims:
            lines.append(f"  [{c.verdict.upper()}] {c.text}\n      {c.detail}")
        if self.figure is not None:
            lines.append(f"  figure: {self.figure}")
        lines.append(f"  time: {self.seconds:.1f} s")
        return "\n".join(lines)

    def markdown(self) -> str:
        """Section of ``paper_results.md``."""
        out = [f"## {self.name}: {self.title}", "", markdown_table(self.headers, self.rows), ""]
        out += [f"- {n}" for n in self.notes]
        if self.notes:
            out.append("")
        out += ["| claim | verdict | measured |", "| --- | --- | --- |"]
        out += [f"| {c.text} | **{c.verdict}** | {c.detail} |" for c in self.claims]
        out.append("")
        if self.figure is not None:
            out += [f"![{self.name}]({self.figure.name})", ""]
        out.append(f"Run time: {self.seconds:.1f} s.")
        out.append("")
        return "\n".join(out)


def resolve_data_dir(data_dir: str | Path | None) -> Path:
    """The folder of the paper data, or :class:`DataMissing` naming where it was looked for."""
    d = Path(data_dir) if data_dir is not None else find_data_dir()
    if d is None or not (d / "writing_2d.npz").is_file():
        where = str(data_dir) if data_dir is not None else "$TLFSD_DATA and ../shared/data"
        raise DataMissing(f"the paper's demonstration sets were not found in {where}; "
                          "put them in ../shared/data beside the project or set TLFSD_DATA")
    return d


@contextlib.contextmanager
def data_dir_env(data_dir: Path) -> Iterator[None]:
    """Point ``$TLFSD_DATA`` at ``data_dir`` for the duration (for helpers that only search, e.g. demo.py)."""
    old = os.environ.get("TLFSD_DATA")
    os.environ["TLFSD_DATA"] = str(data_dir)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("TLFSD_DATA", None)
        else:
            os.environ["TLFSD_DATA"] = old


def to_np(x: Any) -> np.ndarray:
    """A tensor or array-like as a float64 NumPy array."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _cell(v: Any) -> str:
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        v = float(v)
        if v == 0:
            return "0"
        if abs(v) >= 1e4 or abs(v) < 1e-3:
            return f"{v:.2e}"
        return f"{v:.3g}" if abs(v) < 10 else f"{v:.1f}"
    return "-" if v is None else str(v)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Fixed-width text table (first column left-aligned, the rest right-aligned)."""
    cells = [[str(h) for h in headers]] + [[_cell(v) for v in r] for r in rows]
    w = [max(len(r[j]) for r in cells) for j in range(len(headers))]
    fmt = lambda r: "  ".join(c.ljust(w[0]) if j == 0 else c.rjust(w[j]) for j, c in enumerate(r))
    return "\n".join([fmt(cells[0]), "  ".join("-" * x for x in w)] + [fmt(r) for r in cells[1:]])


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """GitHub markdown table."""
    lines = ["| " + " | ".join(headers) + " |", "| " + " | ".join("---" for _ in headers) + " |"]
    lines += ["| " + " | ".join(_cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def new_figure(ncols: int, width: float = 5.2, height: float = 4.6, nrows: int = 1):
    """A headless matplotlib figure of ``nrows x ncols`` panels (inches per panel): ``(fig, flat axes list)``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
    return fig, [a for row in axes for a in row]


def save_figure(fig, out_dir: str | Path, name: str) -> Path:
    """Write ``out_dir/name`` at 130 dpi and close the figure; returns the path."""
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def mark_constraints(ax, constraints: Mapping[int, Any], n_points: int, *, legend: bool = True) -> None:
    """Mark start (triangle), via-points (diamonds) and goal (star) of ``{time index: point}``."""
    first = True
    for i, v in sorted(constraints.items(), key=lambda kv: kv[0] % n_points):
        p = to_np(v).reshape(-1)
        j = i % n_points
        if j == 0:
            ax.plot(p[0], p[1], "^", ms=11, color="black", mfc="#ffe066", mew=1.5, zorder=7,
                    label="start" if legend else None)
        elif j == n_points - 1:
            ax.plot(p[0], p[1], "*", ms=15, color="black", mfc="#ffe066", mew=1.2, zorder=7,
                    label="goal" if legend else None)
        else:
            ax.plot(p[0], p[1], "D", ms=8, color="black", mfc="#ffe066", mew=1.5, zorder=7,
                    label=(f"via-point (t={j})" if first else None) if legend else None)
            first = False


def run_example(run: Callable[..., ExperimentResult], argv: Sequence[str] | None = None, doc: str | None = None) -> int:
    """Command line of an example script: ``--out`` and ``--data``; skips (exit 0) without the data."""
    p = argparse.ArgumentParser(description=doc)
    p.add_argument("--out", default="out", help="folder for the figure (default: out)")
    p.add_argument("--data", default=None, help="folder of the paper data (default: $TLFSD_DATA or ../shared/data)")
    args = p.parse_args(argv)
    try:
        res = run(out_dir=args.out, data_dir=args.data)
    except DataMissing as e:
        print(f"skipped: {e}")
        return 0
    print(res.text())
    return 0
