"""Command line end to end (tlfsd_torch.cli): fit -> reproduce -> export on a tiny dataset, and its errors."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local dataset never needs the hub
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from tlfsd_torch import cli  # noqa: E402
from tlfsd_torch.datasets import export_dataset, load_labelled_episodes  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """2-D reaching: 3 successful demos over a bump, 2 failed straight ones; 25-40 frames each."""
    rng = np.random.default_rng(3)
    eps, labels = [], []
    for i in range(5):
        T = 25 + 3 * i
        s = np.linspace(0.0, 1.0, T)
        amp = 0.3 + 0.05 * rng.normal() if i < 3 else 0.02 * rng.normal()
        X = np.stack([s, amp * np.sin(np.pi * s)], axis=1) + rng.normal(0, 0.003, (T, 2))
        eps.append(X)
        labels.append(i < 3)
    root = export_dataset(tmp_path_factory.mktemp("cli") / "tiny", "test/tiny", eps, labels, fps=10)
    return root


def test_fit_reproduce_export_end_to_end(tiny, tmp_path, capsys):
    model_path = tmp_path / "m.safetensors"
    assert cli.main(["fit", "--dataset", str(tiny), "--n-points", "40", "--out", str(model_path)]) == 0
    assert "3 successful and 2 failed" in capsys.readouterr().out
    from tlfsd_torch.io import load_model

    model = load_model(model_path)
    start, goal = torch.tensor([0.0, 0.02], dtype=torch.float64), torch.tensor([1.0, 0.0], dtype=torch.float64)

    csv = tmp_path / "t.csv"
    assert cli.main(["reproduce", "--model", str(model_path), "--start", "0,0.02", "--goal", "1,0",
                     "--out", str(csv)]) == 0
    X = np.loadtxt(csv, delimiter=",")
    np.testing.assert_allclose(X, model.reproduce({0: start, -1: goal}).numpy(), rtol=0, atol=1e-12)
    assert X.shape == (40, 2) and np.allclose(X[0], [0, 0.02]) and np.allclose(X[-1], [1, 0])

    npy = tmp_path / "t.npy"
    assert cli.main(["reproduce", "--model", str(model_path), "--start", "0,0.02", "--via", "20:0.5,0.35",
                     "--goal", "1,0", "--out", str(npy)]) == 0
    Y = np.load(npy)
    np.testing.assert_allclose(Y[20], [0.5, 0.35], atol=1e-9)

    capsys.readouterr()
    assert cli.main(["reproduce", "--model", str(model_path), "--start", "0,0.02", "--goal", "1,0"]) == 0
    assert np.loadtxt(capsys.readouterr().out.splitlines(), delimiter=",").shape == (40, 2)  # CSV on stdout

    # export from a starts file (start and goal per row) ...
    starts = tmp_path / "starts.csv"
    S = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.05, 1.0, 0.02], [0.02, -0.03, 0.98, 0.0]])
    np.savetxt(starts, S, delimiter=",")
    out = tmp_path / "repro"
    assert cli.main(["export", "--model", str(model_path), "--starts", str(starts), "--dataset-out", str(out),
                     "--repo-id", "test/repro", "--fps", "20"]) == 0
    with pytest.warns(UserWarning, match="no failed"):
        L = load_labelled_episodes(out)
    assert L.fps == 20 and L.successful_episodes == [0, 1, 2] and L.failed == []
    ref = model.reproduce({0: torch.tensor(S[:, :2]), -1: torch.tensor(S[:, 2:])})
    for i, Z in enumerate(L.successful):
        assert torch.equal(Z, ref[i].float().double())  # the exported tensors to float32 precision
    # ... and from another dataset's episode ends, labelled failed
    out2 = tmp_path / "repro2"
    assert cli.main(["export", "--model", str(model_path), "--from-dataset", str(tiny), "--dataset-out", str(out2),
                     "--label", "failed", "--task", "replay"]) == 0
    with pytest.warns(UserWarning, match="no successful"):
        L2 = load_labelled_episodes(out2)
    assert len(L2.failed) == 5 and L2.tasks[0] == ("replay",)


def test_cli_label_columns_and_errors(tiny, tmp_path, capsys):
    m = tmp_path / "m.safetensors"
    assert cli.main(["fit", "--dataset", str(tiny), "--columns", "x,y", "--label", "episodes-success:0,1,2",
                     "--episodes", "0-4", "--time-range", "0:", "--n-points", "30", "--out", str(m)]) == 0
    assert "3 successful and 2 failed" in capsys.readouterr().out
    # errors: exit status 2 and a one-line message, no traceback
    assert cli.main(["fit", "--dataset", str(tmp_path / "nowhere"), "--out", str(m)]) == 2
    assert "no dataset folder" in capsys.readouterr().err
    assert cli.main(["fit", "--dataset", str(tiny), "--columns", "x,q", "--out", str(m)]) == 2
    assert "no entries named ['q']" in capsys.readouterr().err
    assert cli.main(["fit", "--dataset", str(tiny), "--label", "bogus", "--out", str(m)]) == 2
    assert "--label" in capsys.readouterr().err
    assert cli.main(["fit", "--dataset", str(tiny), "--label", "feature:next.fail", "--out", str(m)]) == 2
    assert "no 'next.fail' feature" in capsys.readouterr().err
    assert cli.main(["reproduce", "--model", str(tmp_path / "none.safetensors"), "--start", "0,0"]) == 2
    assert "no model file" in capsys.readouterr().err
    assert cli.main(["reproduce", "--model", str(m), "--start", "0,a"]) == 2
    starts = tmp_path / "s.csv"
    np.savetxt(starts, np.zeros((2, 3)), delimiter=",")
    assert cli.main(["export", "--model", str(m), "--starts", str(starts), "--dataset-out", str(tmp_path / "o")]) == 2
    assert "3 columns" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["fit"])  # argparse: --dataset and --out are required


def test_fit_progress_bars_on_stderr_and_off_with_no_progress(tiny, tmp_path, capsys, monkeypatch):
    from tlfsd_torch import TLFSD

    seen = []
    real_fit = TLFSD.fit

    def fit(self, successful=None, failed=None, progress=False):  # a fit that takes progress
        seen.append(progress)
        return real_fit(self, successful, failed)

    monkeypatch.setattr(TLFSD, "fit", fit)
    m = tmp_path / "m.safetensors"
    capsys.readouterr()
    assert cli.main(["fit", "--dataset", str(tiny), "--n-points", "30", "--out", str(m)]) == 0
    out, err = capsys.readouterr()
    assert seen == [True] and "load" in err and "/5 " in err and "loaded 3 successful and 2 failed" in err
    assert "\r" not in out and "%|" not in out and "3 successful and 2 failed" in out  # bars never on stdout
    assert cli.main(["fit", "--dataset", str(tiny), "--n-points", "30", "--out", str(m), "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert seen == [True, False] and "%|" not in err and "\r" not in err and "loaded" in err
    args = cli.build_parser().parse_args(["export", "--model", "m", "--starts", "s", "--dataset-out", "o",
                                          "--no-progress"])
    assert args.progress is False


def test_paper_subcommand_without_module(monkeypatch, capsys):
    import importlib

    real = importlib.import_module

    def fake(name, *a, **k):
        if name == "tlfsd_torch.paper":
            raise ModuleNotFoundError("No module named 'tlfsd_torch.paper'", name="tlfsd_torch.paper")
        return real(name, *a, **k)

    monkeypatch.setattr(cli.importlib, "import_module", fake)
    assert cli.main(["paper", "--anything"]) == 2
    assert "tlfsd_torch.paper" in capsys.readouterr().err


def test_paper_and_demo_dispatch(monkeypatch):
    import sys
    import types

    import tlfsd_torch.demo as demo  # before the stand-in below: the demo imports the paper's reaching experiment

    seen = {}
    mod = types.ModuleType("tlfsd_torch.paper")
    mod.main = lambda argv: seen.setdefault("argv", argv) and 0
    monkeypatch.setitem(sys.modules, "tlfsd_torch.paper", mod)
    assert cli.main(["paper", "--only", "x"]) == 0 and seen["argv"] == ["--only", "x"]
    monkeypatch.setattr(demo, "run_demo", lambda out: seen.setdefault("demo", out))
    assert cli.main(["demo", "--out", "somewhere"]) == 0 and seen["demo"] == "somewhere"
    from tlfsd_torch.__main__ import main as dunder_main

    assert dunder_main is cli.main


def test_fit_defaults_are_the_config_defaults():
    import dataclasses

    from tlfsd_torch.config import TLFSDConfig

    defaults = {f.name: f.default for f in dataclasses.fields(TLFSDConfig)}
    args = cli.build_parser().parse_args(["fit", "--dataset", "d", "--out", "m.safetensors"])
    for name in ("n_points", "n_components", "smoothness", "failure_strength", "divergence_budget", "resample"):
        assert getattr(args, name) == defaults[name], name
    args = cli.build_parser().parse_args(["fit", "--dataset", "d", "--out", "m", "--n-components", "3",
                                          "--resample", "time", "--failure-strength", "0.2"])
    assert (args.n_components, args.resample, args.failure_strength) == (3, "time", 0.2)
