"""Several command-line runs in ONE fresh interpreter, so that their heavy imports (torch, lerobot) are paid once.

Each run gets its own ``sys.argv``, its own stdout and stderr (redirected at the file-descriptor level, so
logging handlers and C extensions land there too) and its own exit status, as if it had been its own
process: a console entry point (``lerobot-eval``: the function the installed command calls, looked up in the
distribution's ``console_scripts``) or a script (``python script.py``: run as ``__main__``).

The parent side is :func:`run_in_one_interpreter`; ``python batch_runs.py SPEC.json`` is the child side.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import runpy
import subprocess
import sys
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

TAIL = 6000


@dataclass
class Run:
    """One command: ``entry_point`` (a console_scripts name) or ``script`` (a path), with ``argv``."""

    name: str
    argv: list[str]
    entry_point: str | None = None
    script: str | None = None


@dataclass
class Result:
    name: str
    cmd: str
    returncode: int | None  # None: the interpreter never finished this run (crash or timeout)
    stdout: str = ""
    stderr: str = ""
    note: str = field(default="")

    @property
    def message(self) -> str:
        return (f"{self.name}: `{self.cmd}` failed ({self.returncode}){self.note}\n"
                f"--- stdout (tail) ---\n{self.stdout[-3000:]}\n--- stderr (tail) ---\n{self.stderr[-TAIL:]}")

    def check(self) -> Result:
        assert self.returncode == 0, self.message
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Result:
        return cls(**d)


def command_line(run: Run) -> str:
    head = run.entry_point if run.entry_point else f"python {run.script}"
    return " ".join([head, *run.argv])


def run_in_one_interpreter(runs: list[Run], workdir: Path, cwd: Path, timeout: float,
                           env: dict[str, str] | None = None) -> list[Result]:
    """Run ``runs`` one after the other in one new interpreter (environment: ``env``, else this process's);
    a result per run."""
    workdir.mkdir(parents=True, exist_ok=True)
    spec = workdir / "spec.json"
    spec.write_text(json.dumps([asdict(r) for r in runs]))
    note = f" (run {{i}} of {len(runs)} in one interpreter: {Path(__file__).name})"
    try:
        p = subprocess.run([sys.executable, __file__, str(spec)], cwd=cwd, env=dict(os.environ) if env is None else env,
                           capture_output=True, text=True, timeout=timeout)
        died = "" if p.returncode == 0 else (f"\n--- the interpreter exited {p.returncode} ---\n"
                                             f"{p.stdout[-2000:]}\n{p.stderr[-TAIL:]}")
    except subprocess.TimeoutExpired as e:
        died = f"\n--- the interpreter ran past {timeout} s ---\n{_text(e.stderr)[-TAIL:]}"
    out = []
    for i, run in enumerate(runs):
        rc_file = workdir / f"run{i}.rc"
        rc = int(rc_file.read_text()) if rc_file.exists() else None
        out.append(Result(run.name, command_line(run), rc, _read(workdir / f"run{i}.out"),
                          _read(workdir / f"run{i}.err") + (died if rc is None else ""),
                          note.format(i=i + 1)))
    return out


def _text(b: bytes | str | None) -> str:
    return b.decode(errors="replace") if isinstance(b, bytes) else (b or "")


def _read(p: Path) -> str:
    return p.read_text(errors="replace") if p.exists() else ""


def _entry_point(name: str):
    (ep,) = importlib.metadata.entry_points(group="console_scripts", name=name)
    return ep.load(), str(Path(sys.executable).parent)  # a console script's sys.path[0]: its bin folder


def _exit_status(code: object) -> int:
    """What the interpreter would exit with after ``sys.exit(code)``."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _one(run: dict) -> int:
    if run["entry_point"]:
        func, path0 = _entry_point(run["entry_point"])
        sys.argv = [run["entry_point"], *run["argv"]]
        sys.path[0] = path0
        try:
            return _exit_status(func())
        except SystemExit as e:
            return _exit_status(e.code)
    script = str(Path(run["script"]).resolve())
    sys.argv = [run["script"], *run["argv"]]
    sys.path[0] = str(Path(script).parent)
    try:
        runpy.run_path(script, run_name="__main__")
        return 0
    except SystemExit as e:
        return _exit_status(e.code)


def _child(spec: Path) -> None:
    runs = json.loads(spec.read_text())
    for i, run in enumerate(runs):
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        with open(spec.parent / f"run{i}.out", "w") as out, open(spec.parent / f"run{i}.err", "w") as err:
            os.dup2(out.fileno(), 1)
            os.dup2(err.fileno(), 2)
            try:
                rc = _one(run)
            except BaseException:  # noqa: BLE001 - reported as the run's failure, like an uncaught exception
                traceback.print_exc()
                rc = 1
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                for fd in saved:
                    os.close(fd)
        (spec.parent / f"run{i}.rc").write_text(str(rc))


if __name__ == "__main__":
    _child(Path(sys.argv[1]))
