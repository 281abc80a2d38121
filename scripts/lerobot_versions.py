"""LeRobot version matrix: the dataset, policy and plugin tests against several lerobot releases.

For each ``VERSION:PYTHON`` entry this builds a fresh virtual environment *outside* the repository
(``ROOT/<version>-py<python>/venv``), installs the project (from a snapshot of the working tree, non-editable,
so nothing is written into the repository) with its ``lerobot,kinematics,gym,dev`` extras and
``lerobot[dataset]==VERSION`` pinned, plus the two plugin distributions of ``plugins/`` (``--no-deps``), and
runs the tests with that environment's python from the repository root, ``PYTHONPATH`` pointing at the
repository's sources (so the tests, ``python -m tlfsd_torch`` and the plugins all use the working tree's code;
the installed copy only supplies the dependencies, metadata and console scripts). One install at a time.

    python scripts/lerobot_versions.py                         # default matrix, results in /tmp/tlfsd_lerobot_matrix
    python scripts/lerobot_versions.py --matrix 0.7.1:3.12     # one entry
    python scripts/lerobot_versions.py --matrix '0.6.*:3.12' --reuse      # newest 0.6.x, keep an existing env
    python scripts/lerobot_versions.py --report                 # only print the table of ROOT/results.json

Entries of an earlier results file for other versions are kept (``--fresh`` drops them); ``--reuse`` keeps the
venv of an entry whose earlier install succeeded and only reruns its tests.

A version may be ``X.Y.*``: the newest X.Y.z that ``pip index versions lerobot`` lists for that python.
Writes ``ROOT/results.json`` (updated after every entry) and prints a table; per entry, ``ROOT/<entry>/``
holds ``install.log``, ``freeze.txt``, ``pytest.log`` and ``junit.xml``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ROOT = Path("/tmp/tlfsd_lerobot_matrix")
DEFAULT_MATRIX = ("0.4.4:3.11", "0.6.*:3.12", "0.7.1:3.12")
DEFAULT_TESTS = ("tests/datasets/test_datasets.py", "tests/test_cli.py", "tests/policies/test_lerobot_policy.py",
                 "tests/test_lerobot_cli.py")
EXTRAS = "lerobot,kinematics,gym,dev"
PLUGINS = ("plugins/lerobot_env_tlfsd", "plugins/lerobot_policy_tlfsd")
KEY_PACKAGES = ("lerobot", "torch", "torchvision", "datasets", "huggingface-hub", "gymnasium", "numpy", "pyarrow",
                "draccus", "pytorch-kinematics", "tlfsd_torch", "lerobot_env_tlfsd", "lerobot_policy_tlfsd")


def find_python(ver: str, overrides: dict[str, str]) -> str:
    if ver in overrides:
        return overrides[ver]
    pyenv = Path.home() / ".pyenv" / "versions"
    cands = sorted(pyenv.glob(f"{ver}.*/bin/python{ver}"), reverse=True) if pyenv.is_dir() else []
    for c in cands:
        if c.is_file():
            return str(c)
    found = shutil.which(f"python{ver}")
    if found:
        return found
    raise SystemExit(f"no python {ver} found (pass --python {ver}=PATH)")


def _vkey(v: str) -> tuple:
    return tuple(int(p) if p.isdigit() else -1 for p in re.split(r"[.]", v))


def resolve_version(spec: str, python: str) -> str:
    """``X.Y.*`` -> the newest ``X.Y.z`` release of lerobot that pip lists for ``python``; else ``spec``."""
    if not spec.endswith(".*"):
        return spec
    prefix = spec[:-1]  # "0.6."
    r = subprocess.run([python, "-m", "pip", "index", "versions", "lerobot"], capture_output=True, text=True,
                       timeout=300)
    m = re.search(r"Available versions:\s*(.+)", r.stdout)
    if not m:
        raise SystemExit(f"pip index versions lerobot gave no list:\n{r.stdout}\n{r.stderr}")
    vers = [v.strip() for v in m.group(1).split(",")]
    ok = [v for v in vers if v.startswith(prefix) and re.fullmatch(r"[0-9.]+", v)]
    if not ok:
        raise SystemExit(f"no lerobot {spec} for {python}; pip lists {vers}")
    return max(ok, key=_vkey)


def snapshot_source(dest: Path) -> Path:
    """The working tree's files (tracked and untracked-but-not-ignored) copied to ``dest``: the install builds
    there, so no ``build/`` or ``*.egg-info`` is written into the repository."""
    out = subprocess.run(["git", "ls-files", "-z", "-co", "--exclude-standard"], cwd=REPO, capture_output=True,
                         check=True).stdout.decode()
    if dest.exists():
        shutil.rmtree(dest)
    for rel in filter(None, out.split("\0")):
        src = REPO / rel
        if not src.is_file():  # deleted in the working tree
            continue
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest / rel)
    return dest


def _log_run(cmd: list[str], log, timeout: float, **kw) -> int:
    log.write(f"\n$ {' '.join(cmd)}\n")
    log.flush()
    try:
        return subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, timeout=timeout, **kw).returncode
    except subprocess.TimeoutExpired:
        log.write(f"\n[timed out after {timeout:.0f} s]\n")
        return 124


def _tail(path: Path, n: int = 25) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def install(entry: dict, venv: Path, src: Path, logdir: Path, args) -> bool:
    """Fresh venv + project + pinned lerobot + plugins; fills ``entry['install']``."""
    log_path = logdir / "install.log"
    t0 = time.perf_counter()
    steps = []
    with open(log_path, "w") as log:
        if venv.exists():
            shutil.rmtree(venv)
        steps.append(_log_run([entry["python_exe"], "-m", "venv", str(venv)], log, 300))
        py = str(venv / "bin" / "python")
        env = {**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
        if steps[-1] == 0:
            steps.append(_log_run([py, "-m", "pip", "install", f"{src}[{EXTRAS}]",
                                   f"lerobot[dataset]=={entry['lerobot']}", *args.pip_args], log,
                                  args.install_timeout, env=env))
        if steps[-1] == 0:
            steps.append(_log_run([py, "-m", "pip", "install", "--no-deps", *[str(src / p) for p in PLUGINS]],
                                  log, 600, env=env))
    ok = bool(steps) and all(rc == 0 for rc in steps)
    entry["install"] = {"ok": ok, "seconds": round(time.perf_counter() - t0, 1), "log": str(log_path)}
    if not ok:
        entry["install"]["tail"] = _tail(log_path)
    return ok


def freeze(entry: dict, venv: Path, logdir: Path) -> None:
    py = str(venv / "bin" / "python")
    r = subprocess.run([py, "-m", "pip", "freeze", "--all"], capture_output=True, text=True)
    (logdir / "freeze.txt").write_text(r.stdout)
    code = ("import importlib.metadata as m, json\n"
            f"names = {list(KEY_PACKAGES)!r}\n"
            "out = {}\n"
            "for n in names:\n"
            "    try: out[n] = m.version(n)\n"
            "    except m.PackageNotFoundError: out[n] = None\n"
            "print(json.dumps(out))")
    r = subprocess.run([py, "-c", code], capture_output=True, text=True)
    entry["packages"] = json.loads(r.stdout) if r.returncode == 0 else {"error": r.stderr[-2000:]}


def test_env() -> dict:
    pp = os.pathsep.join([str(REPO), *[str(REPO / p) for p in PLUGINS]])
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": pp,
            "PYTHONDONTWRITEBYTECODE": "1", "HF_HUB_OFFLINE": os.environ.get("HF_HUB_OFFLINE", "1"),
            "TOKENIZERS_PARALLELISM": "false"}


def where_imports(entry: dict, venv: Path) -> None:
    """Which files the test environment imports (the repository's sources, lerobot of the venv)."""
    code = ("import importlib, json\n"
            "out = {}\n"
            "for n in ('lerobot', 'tlfsd_torch', 'lerobot_env_tlfsd', 'lerobot_policy_tlfsd'):\n"
            "    try: out[n] = importlib.import_module(n).__file__\n"
            "    except Exception as e: out[n] = f'{type(e).__name__}: {e}'\n"
            "print(json.dumps(out))")
    r = subprocess.run([str(venv / "bin" / "python"), "-c", code], cwd=REPO, env=test_env(), capture_output=True,
                       text=True, timeout=300)
    entry["imports"] = json.loads(r.stdout) if r.returncode == 0 else {"error": r.stderr[-3000:]}


def parse_junit(path: Path) -> dict:
    res = {"passed": 0, "failed": 0, "errors": 0, "skipped": 0, "failures": [], "skips": []}
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        res["parse_error"] = str(e)
        return res
    for tc in root.iter("testcase"):
        name = f"{tc.get('classname', '')}::{tc.get('name', '')}"
        kinds = {child.tag: child for child in tc}
        if "failure" in kinds or "error" in kinds:
            tag = "failure" if "failure" in kinds else "error"
            el = kinds[tag]
            res["failed" if tag == "failure" else "errors"] += 1
            text = (el.text or "").strip()
            msg = el.get("message") or ""
            if msg in ("", "collection failure"):  # a collection error: its exception line instead
                lines = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("E ")]
                msg = f"{msg}: {lines[-1]}" if lines else msg
            res["failures"].append({"test": name, "kind": tag, "message": msg[:1500],
                                    "detail": text[-4000:]})
        elif "skipped" in kinds:
            res["skipped"] += 1
            res["skips"].append({"test": name, "reason": (kinds["skipped"].get("message") or "")[:500]})
        else:
            res["passed"] += 1
    return res


def run_tests(entry: dict, venv: Path, logdir: Path, args) -> None:
    junit, log_path = logdir / "junit.xml", logdir / "pytest.log"
    junit.unlink(missing_ok=True)
    cmd = [str(venv / "bin" / "python"), "-m", "pytest", "-p", "no:cacheprovider", "-rfEs",
           "--continue-on-collection-errors",
           f"--junitxml={junit}", *args.tests, *args.pytest_args]
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        rc = _log_run(cmd, log, args.test_timeout, cwd=REPO, env=test_env())
    res = parse_junit(junit)
    res.update(rc=rc, seconds=round(time.perf_counter() - t0, 1), log=str(log_path), command=" ".join(cmd))
    if rc not in (0, 1) and not res["failures"]:
        res["tail"] = _tail(log_path, 40)
    entry["tests"] = res


def verdict(entry: dict) -> str:
    if not entry.get("install", {}).get("ok"):
        return "INSTALL FAILED"
    t = entry.get("tests")
    if not t:
        return "NOT RUN"
    if t["failed"] or t["errors"]:
        return "FAIL"
    if t["rc"] not in (0,):
        return f"FAIL (pytest rc {t['rc']})"
    if t["passed"] == 0:
        return "NOTHING RAN"
    return "PASS"


def print_table(results: list[dict]) -> None:
    head = ("lerobot", "python", "install s", "tests s", "passed", "failed", "errors", "skipped", "verdict")
    results = sorted(results, key=lambda e: (_vkey(e.get("lerobot", "0")), e["python"]))
    rows = []
    for e in results:
        t = e.get("tests") or {}
        rows.append((e.get("lerobot", e["spec"]), e.get("python_version", e["python"]),
                     str(e.get("install", {}).get("seconds", "")), str(t.get("seconds", "")),
                     *(str(t.get(k, "")) for k in ("passed", "failed", "errors", "skipped")), e.get("verdict", "")))
    w = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w[i]) for i, c in enumerate(r))
    print(line(head))
    print("  ".join("-" * x for x in w))
    for r in rows:
        print(line(r))
    for e in results:
        t = e.get("tests") or {}
        if t.get("failures"):
            f = t["failures"][0]
            print(f"\n[{e['lerobot']}] first {f['kind']} ({len(t['failures'])} in all): {f['test']}\n"
                  f"    {f['message'][:600]}")
        elif not e.get("install", {}).get("ok") and e.get("install"):
            print(f"\n[{e.get('lerobot', e['spec'])}] install failed; log tail:\n{e['install'].get('tail', '')}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--matrix", nargs="+", default=list(DEFAULT_MATRIX), metavar="VERSION:PYTHON",
                    help=f"lerobot version (X.Y.z or X.Y.*) and python minor version; "
                         f"default {' '.join(DEFAULT_MATRIX)}")
    ap.add_argument("--root", type=Path, default=DEFAULT_ROOT, help="where the envs and logs go (outside the repo)")
    ap.add_argument("--json", type=Path, default=None, help="results file (default ROOT/results.json)")
    ap.add_argument("--python", action="append", default=[], metavar="VER=PATH",
                    help="interpreter for a python version, e.g. 3.11=/usr/bin/python3.11 (default: pyenv, PATH)")
    ap.add_argument("--tests", nargs="+", default=list(DEFAULT_TESTS), help="test paths, relative to the repo")
    ap.add_argument("--pytest-args", nargs=argparse.REMAINDER, default=[], help="passed on to pytest (put last)")
    ap.add_argument("--pip-args", nargs="*", default=[], help="extra arguments for the main pip install")
    ap.add_argument("--reuse", action="store_true", help="keep an env whose earlier install succeeded")
    ap.add_argument("--install-timeout", type=float, default=3600.0)
    ap.add_argument("--test-timeout", type=float, default=3600.0)
    ap.add_argument("--fresh", action="store_true",
                    help="drop the results file's entries for versions not in this run (default: keep them)")
    ap.add_argument("--report", action="store_true", help="only print the table of the results file")
    args = ap.parse_args(argv)

    root = args.root.resolve()
    if root == REPO or REPO in root.parents:
        ap.error("--root must lie outside the repository")
    json_path = args.json or root / "results.json"
    if args.report:
        print_table(json.loads(json_path.read_text())["results"])
        return 0
    overrides = dict(p.split("=", 1) for p in args.python)
    root.mkdir(parents=True, exist_ok=True)
    earlier = json.loads(json_path.read_text()).get("results", []) if json_path.is_file() and not args.fresh else []
    previous = {e.get("dir"): e for e in earlier}

    src = snapshot_source(root / "src")
    git_rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain"], cwd=REPO, capture_output=True, text=True).stdout
    doc = {"repo": str(REPO), "git_head": git_rev, "working_tree_changes": dirty.splitlines(),
           "extras": EXTRAS, "tests": args.tests, "started": time.strftime("%Y-%m-%d %H:%M:%S"), "results": []}
    for spec in args.matrix:
        ver_spec, _, pyver = spec.partition(":")
        pyver = pyver or f"{sys.version_info.major}.{sys.version_info.minor}"
        python_exe = find_python(pyver, overrides)
        entry = {"spec": spec, "python": pyver, "python_exe": python_exe}
        doc["results"].append(entry)
        try:
            entry["python_version"] = subprocess.run(
                [python_exe, "-c", "import platform; print(platform.python_version())"], capture_output=True,
                text=True).stdout.strip()
            entry["lerobot"] = resolve_version(ver_spec, python_exe)
            name = f"{entry['lerobot']}-py{pyver}"
            logdir, venv = root / name, root / name / "venv"
            logdir.mkdir(parents=True, exist_ok=True)
            entry["dir"] = str(logdir)
            print(f"== lerobot {entry['lerobot']} on python {entry['python_version']} -> {venv}", flush=True)
            prev = previous.get(str(logdir))
            if args.reuse and prev and prev.get("install", {}).get("ok") and (venv / "bin" / "python").is_file():
                entry["install"] = {**prev["install"], "reused": True}
            else:
                install(entry, venv, src, logdir, args)
            print(f"   install: {'ok' if entry['install']['ok'] else 'FAILED'} in {entry['install']['seconds']} s",
                  flush=True)
            if entry["install"]["ok"]:
                freeze(entry, venv, logdir)
                where_imports(entry, venv)
                run_tests(entry, venv, logdir, args)
                t = entry["tests"]
                print(f"   tests: {t['passed']} passed, {t['failed']} failed, {t['errors']} errors, "
                      f"{t['skipped']} skipped in {t['seconds']} s", flush=True)
        except Exception as e:  # record and go on with the next entry
            entry["error"] = f"{type(e).__name__}: {e}"
        except SystemExit as e:
            entry["error"] = str(e)
        entry["verdict"] = verdict(entry) if "error" not in entry else "ERROR"
        entry["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
        json_path.write_text(json.dumps(_merged(doc, earlier), indent=2))
    print()
    print_table(_merged(doc, earlier)["results"])
    print(f"\nresults: {json_path}")
    return 0 if all(e["verdict"] == "PASS" for e in doc["results"]) else 1


def _merged(doc: dict, earlier: list[dict]) -> dict:
    """This run's entries, plus the earlier results file's entries for other versions (unless --fresh)."""
    mine = {e.get("dir") for e in doc["results"]}
    both = [*[e for e in earlier if e.get("dir") not in mine], *doc["results"]]
    return {**doc, "results": sorted(both, key=lambda e: (_vkey(e.get("lerobot", "0")), e["python"]))}


if __name__ == "__main__":
    sys.exit(main())
