"""LeRobot integration: loader, label rules, errors, exporter round trip, shipped datasets (tlfsd_torch.datasets)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

# a local dataset never needs the hub: make any accidental hub call fail at once
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from tlfsd_torch.datasets import (  # noqa: E402
    CallableLabel,
    ColumnSelectionError,
    DatasetNotFoundError,
    DatasetWarning,
    EpisodeDataset,
    EpisodeLabel,
    EpisodeSelectionError,
    MissingFeatureError,
    MissingLabelError,
    NoEpisodesError,
    NoLabelSourceError,
    OneLabelWarning,
    TaskLabel,
    collate_episodes,
    export_dataset,
    fit_from_dataset,
    load_labelled_episodes,
    open_dataset,
    parse_columns,
)
from tlfsd_torch.errors import InputError, NonFiniteInputError  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "data"


def _lerobot():
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


def _write_manual(root: Path, episodes, success, tasks, *, fps=10, names=("a", "b", "c"), with_success=True):
    """A dataset written with lerobot's own API (not the project's exporter)."""
    feats = {"observation.state": {"dtype": "float32", "shape": (len(names),), "names": list(names)}}
    if with_success:
        feats["next.success"] = {"dtype": "bool", "shape": (1,), "names": None}
    ds = _lerobot().create("test/manual", fps=fps, features=feats, root=root, use_videos=False)
    for X, s, task in zip(episodes, success, tasks, strict=True):
        for t in range(X.shape[0]):
            frame = {"observation.state": X[t], "task": task}
            if with_success:
                frame["next.success"] = np.array([bool(s[t])])
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def manual(tmp_path_factory):
    """5 episodes of different lengths; 0, 2, 3 successful (success reached mid-episode or at the end)."""
    rng = np.random.default_rng(0)
    lengths = [12, 20, 15, 9, 17]
    eps = [rng.normal(size=(T, 3)).astype(np.float32) for T in lengths]
    ok = [True, False, True, True, False]
    success = []
    for T, o in zip(lengths, ok, strict=True):
        s = np.zeros(T, bool)
        if o:
            s[T // 2:] = True  # success reached in the middle and held
        success.append(s)
    tasks = ["reach (good)", "reach (bad)", "reach (good)", "reach (good)", "reach (bad)"]
    root = _write_manual(tmp_path_factory.mktemp("manual") / "ds", eps, success, tasks)
    return root, eps, ok


# ------------------------------------------------------------------------------------------- loader


def test_manual_dataset_loads_into_the_right_split(manual):
    root, eps, ok = manual
    L = load_labelled_episodes(root)
    assert L.successful_episodes == [i for i, o in enumerate(ok) if o]
    assert L.failed_episodes == [i for i, o in enumerate(ok) if not o]
    for e, X in zip(L.successful_episodes + L.failed_episodes, L.successful + L.failed, strict=True):
        assert X.dtype == torch.float64 and X.shape == eps[e].shape
        # float32 -> float64 is exact: positions equal what was written, bit for bit
        assert torch.equal(X, torch.from_numpy(eps[e]).double())
    assert L.fps == 10 and L.names == ["a", "b", "c"] and L.tasks[0] == ("reach (good)",)


def test_column_selection(manual):
    root, eps, _ = manual
    by_name = load_labelled_episodes(root, columns=["c", "a"])
    assert by_name.names == ["c", "a"] and by_name.columns == [2, 0]
    assert torch.equal(by_name.successful[0], torch.from_numpy(eps[0][:, [2, 0]]).double())
    assert load_labelled_episodes(root, columns=slice(0, 2)).n_dims == 2
    assert load_labelled_episodes(root, columns=[1]).successful[0].shape == (12, 1)
    assert parse_columns("0:2") == slice(0, 2) and parse_columns("0,2") == [0, 2] and parse_columns("x,y") == ["x", "y"]
    with pytest.raises(ColumnSelectionError, match=r"no entries named \['q'\].*\['a', 'b', 'c'\]"):
        load_labelled_episodes(root, columns=["a", "q"])
    with pytest.raises(ColumnSelectionError, match="out of range"):
        load_labelled_episodes(root, columns=[0, 5])
    with pytest.raises(ColumnSelectionError, match="selects no entry"):
        load_labelled_episodes(root, columns=slice(3, 5))


def test_label_rules_filters_and_time_range(manual):
    root, eps, ok = manual
    assert load_labelled_episodes(root, label=TaskLabel(successful=r"\(good\)")).successful_episodes == [0, 2, 3]
    assert load_labelled_episodes(root, label=TaskLabel(failed=["reach (bad)"])).failed_episodes == [1, 4]
    assert load_labelled_episodes(root, label=EpisodeLabel(successful=[1])).successful_episodes == [1]
    with pytest.warns(DatasetWarning, match="matched neither"):
        L = load_labelled_episodes(root, label={0: True, 1: False})
    assert (L.successful_episodes, L.failed_episodes, L.skipped) == ([0], [1], [2, 3, 4])
    with pytest.warns(DatasetWarning):  # 2 skipped (None), and no failed episode left
        L = load_labelled_episodes(root, label=lambda r: r.length > 14 or None)
    assert L.successful_episodes == [1, 2, 4] and L.failed_episodes == []
    L = load_labelled_episodes(root, episodes=[3, 1])
    assert L.successful_episodes == [3] and L.failed_episodes == [1]
    L = load_labelled_episodes(root, episodes=lambda m: m["length"] >= 15)
    assert sorted(L.successful_episodes + L.failed_episodes) == [1, 2, 4]
    # frames 0.2 s .. 0.5 s at 10 fps: frames 2..5; the label still comes from the whole episode
    L = load_labelled_episodes(root, time_range=(0.2, 0.5))
    assert L.successful_episodes == [0, 2, 3]
    assert torch.equal(L.successful[0], torch.from_numpy(eps[0][2:6]).double())
    with pytest.raises(EpisodeSelectionError, match=r"\[7\]"):
        load_labelled_episodes(root, episodes=[0, 7])
    with pytest.raises(EpisodeSelectionError):
        load_labelled_episodes(root, label=EpisodeLabel(successful=[9]))


def test_loader_errors_are_specific(manual, tmp_path):
    root, eps, _ = manual
    with pytest.raises(MissingFeatureError, match="no feature 'observation.joints'.*observation.state"):
        load_labelled_episodes(root, feature="observation.joints")
    with pytest.raises(NoLabelSourceError, match="no 'next.done' feature"):
        load_labelled_episodes(root, label="next.done")
    # a dataset without any label source: the error names the alternatives and the task strings
    nolab = _write_manual(tmp_path / "nolab", eps[:2], [None, None], ["t0", "t1"], with_success=False)
    with pytest.raises(NoLabelSourceError, match=r"TaskLabel.*\['t0', 't1'\]"):
        load_labelled_episodes(nolab)
    # one label only is allowed (successful-only / failed-only fit) with a clear warning ...
    with pytest.warns(OneLabelWarning, match="no failed demonstrations"):
        L = load_labelled_episodes(root, episodes=[0, 2])
    assert len(L.successful) == 2 and L.failed == []
    with pytest.warns(OneLabelWarning, match="no successful demonstrations"):
        load_labelled_episodes(root, label=TaskLabel(successful="nothing matches this"))
    # ... or an error when asked
    with pytest.raises(MissingLabelError):
        load_labelled_episodes(root, episodes=[1, 4], require_both=True)
    with pytest.raises(NoEpisodesError):
        load_labelled_episodes(root, episodes=lambda m: False)
    # wrong roots
    with pytest.raises(DatasetNotFoundError, match="no dataset folder"):
        load_labelled_episodes(tmp_path / "nowhere")
    with pytest.raises(DatasetNotFoundError, match="no meta/info.json"):
        load_labelled_episodes(root.parent)
    with pytest.raises(DatasetNotFoundError, match="no meta/info.json"):
        load_labelled_episodes(root / "data")
    broken = tmp_path / "broken"
    (broken / "meta").mkdir(parents=True)
    (broken / "meta" / "info.json").write_text((root / "meta" / "info.json").read_text())
    with pytest.raises(DatasetNotFoundError, match="incomplete"):
        open_dataset(broken)
    for cls in (MissingFeatureError, ColumnSelectionError, NoLabelSourceError, DatasetNotFoundError, NoEpisodesError,
                MissingLabelError, EpisodeSelectionError):
        assert issubclass(cls, InputError)


def test_nonfinite_state_raises_or_drops(tmp_path):
    rng = np.random.default_rng(1)
    eps = [rng.normal(size=(8, 2)).astype(np.float32) for _ in range(3)]
    eps[1][4, 0] = np.nan
    s = [np.eye(8, dtype=bool)[-1]] * 3
    root = _write_manual(tmp_path / "nan", eps, [s[0], np.zeros(8, bool), s[0]], ["t"] * 3, names=("x", "y"))
    with pytest.raises(NonFiniteInputError, match="episode 1 .* 1 frame.*frame 4"):
        load_labelled_episodes(root)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        L = load_labelled_episodes(root, nonfinite="drop")
    msgs = [str(x.message) for x in w]
    assert any("episode 1" in m and "dropped" in m for m in msgs) and any("no failed" in m for m in msgs)
    assert L.successful_episodes == [0, 2] and L.skipped == [1]


def test_bulk_read_gives_the_stored_values(manual, tmp_path):
    root, eps, ok = manual
    # positions and a rule's extra column are exactly what lerobot's own (torch-formatted) read gives
    tab = open_dataset(root).hf_dataset.select_columns(["observation.state", "next.success"]).with_format("torch")[:]
    seen = {}

    def rule(r):
        seen[r.episode_index] = r.columns["next.success"]
        return bool(r.columns["next.success"].any())

    L = load_labelled_episodes(root, label=CallableLabel(rule, columns=["next.success"]))
    assert L.successful_episodes == [i for i, o in enumerate(ok) if o]
    assert torch.equal(torch.cat([X for _, X, _ in L.episodes()]), tab["observation.state"].double())
    assert torch.equal(torch.cat([seen[e] for e in range(5)]), tab["next.success"])
    X = L.successful[0]
    X += 1.0  # the returned tensors are writable copies, not views of arrow's read-only buffers
    # a float64 feature comes back exactly (lerobot's torch formatter would round it to float32)
    rng = np.random.default_rng(5)
    Y = [rng.normal(size=(6, 2)) * (1 + 1e-9) for _ in range(2)]
    feats = {"observation.state": {"dtype": "float64", "shape": (2,), "names": ["u", "v"]},
             "next.success": {"dtype": "bool", "shape": (1,), "names": None}}
    ds = _lerobot().create("test/f64", fps=10, features=feats, root=tmp_path / "f64", use_videos=False)
    for k, Z in enumerate(Y):
        for t in range(6):
            ds.add_frame({"observation.state": Z[t], "next.success": np.array([k == 0 and t == 5]), "task": "t"})
        ds.save_episode()
    ds.finalize()
    L64 = load_labelled_episodes(tmp_path / "f64")
    assert torch.equal(L64.successful[0], torch.from_numpy(Y[0])) and torch.equal(L64.failed[0], torch.from_numpy(Y[1]))


def test_loader_progress_bar_is_off_by_default_and_on_stderr(manual, capsys):
    root, _, _ = manual
    capsys.readouterr()
    load_labelled_episodes(root)
    assert capsys.readouterr() == ("", "")
    load_labelled_episodes(root, progress=True)
    out, err = capsys.readouterr()
    assert out == "" and "load" in err and "open" in err and "/5 " in err


def test_fit_from_dataset_passes_progress_to_fit(manual, monkeypatch, capsys):
    from tlfsd_torch import TLFSD

    seen, real_fit = [], TLFSD.fit

    def fit(self, successful=None, failed=None, *, progress=False):
        seen.append(progress)
        return real_fit(self, successful, failed)

    monkeypatch.setattr(TLFSD, "fit", fit)
    root, _, _ = manual
    fit_from_dataset(root, n_points=20)
    fit_from_dataset(root, n_points=20, progress=True)
    assert seen == [False, True] and capsys.readouterr().out == ""


# ------------------------------------------------------------------------------------------- exporter


def test_export_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    lengths = [30, 45, 21, 38]
    X = [np.cumsum(rng.normal(0, 0.01, size=(T, 3)), axis=0) + 0.3 for T in lengths]  # float64, metres
    Q = [rng.uniform(-3.0, 3.0, size=(T, 6)) for T in lengths]  # joints, rad
    labels = [True, False, True, False]
    tasks = ["push", "push", "push again", "push"]
    root = export_dataset(tmp_path / "exp", "me/exported", X, labels, fps=25, tasks=tasks, joints=Q, robot_type="ur5e")

    ds = _lerobot()("me/exported", root=root)
    f = ds.meta.features
    assert f["observation.state"]["shape"] == (3,) and f["observation.state"]["names"] == ["x", "y", "z"]
    assert f["action"]["shape"] == (3,) and f["observation.joints"]["shape"] == (6,)
    assert f["next.success"]["dtype"] == "bool" and f["next.done"]["dtype"] == "bool"
    assert ds.meta.total_episodes == 4 and ds.meta.fps == 25 and ds.meta.total_frames == sum(lengths)
    ep = ds.meta.episodes.select_columns(["length", "tasks"])[:]
    assert list(ep["length"]) == lengths and [t[0] for t in ep["tasks"]] == tasks
    cols = ["observation.state", "action", "next.success", "next.done", "timestamp", "frame_index", "episode_index",
            "observation.joints"]
    tab = ds.hf_dataset.select_columns(cols).with_format("torch")[:]
    start = 0
    for i, T in enumerate(lengths):
        sl = slice(start, start + T)
        start += T
        state = tab["observation.state"][sl]
        assert torch.equal(state, torch.from_numpy(X[i].astype(np.float32)))
        assert torch.equal(tab["action"][sl][:-1], state[1:]) and torch.equal(tab["action"][sl][-1], state[-1])
        succ = tab["next.success"][sl].reshape(-1)
        assert succ[:-1].sum() == 0 and bool(succ[-1]) == labels[i]  # success reached on the last frame only
        done = tab["next.done"][sl].reshape(-1)
        assert done[:-1].sum() == 0 and bool(done[-1])
        np.testing.assert_allclose(tab["timestamp"][sl].numpy(), np.arange(T) / 25, atol=1e-6)
        assert torch.equal(tab["observation.joints"][sl], torch.from_numpy(Q[i].astype(np.float32)))
    # lerobot's own statistics were computed over the data as written
    allX = np.concatenate([x.astype(np.float32) for x in X])
    np.testing.assert_allclose(np.asarray(ds.meta.stats["observation.state"]["mean"]), allX.mean(0), rtol=1e-5)
    # and the loader gives back the exported tensors to float32 precision (exactly the float32 values)
    L = load_labelled_episodes(root, "me/exported")
    assert L.successful_episodes == [0, 2] and L.failed_episodes == [1, 3]
    for e, Y, _ in L.episodes():
        assert torch.equal(Y, torch.from_numpy(X[e].astype(np.float32)).double())
        assert float((Y - torch.from_numpy(X[e])).abs().max()) <= 6e-8 * float(np.abs(X[e]).max())
    J = load_labelled_episodes(root, feature="observation.joints", columns=["joint_0", "joint_5"])
    assert torch.equal(J.successful[0], torch.from_numpy(Q[0][:, [0, 5]].astype(np.float32)).double())
    # every-frame success marking reads back the same under the any() rule
    root2 = export_dataset(tmp_path / "exp2", "me/e2", X, labels, fps=25, success_frames="all")
    assert load_labelled_episodes(root2).successful_episodes == [0, 2]


def test_export_leaves_lerobot_as_it_was(tmp_path):
    # the exporter's faster episode saves are scoped to export_dataset: lerobot's functions are restored
    def embedders():
        return {name: mod.embed_images for name, mod in list(sys.modules.items())
                if name.startswith("lerobot") and callable(getattr(mod, "embed_images", None))}

    open_dataset(SHIPPED / "reaching_2d_obstacle")  # lerobot's dataset modules are loaded
    before = embedders()
    assert before
    X = [np.linspace(0, 1, 10)[:, None] * np.ones((1, 2)) for _ in range(3)]
    root = export_dataset(tmp_path / "e", "me/e", X, [True, False, True])
    assert embedders() == before
    assert load_labelled_episodes(root).successful_episodes == [0, 2]


def test_export_refuses_bad_input(tmp_path):
    X = [np.zeros((5, 2)), np.ones((6, 2))]
    with pytest.raises(InputError, match="2 labels"):
        export_dataset(tmp_path / "a", "me/a", X + X, [True, False])
    with pytest.raises(NonFiniteInputError):
        export_dataset(tmp_path / "b", "me/b", [np.full((4, 2), np.nan)], True)
    export_dataset(tmp_path / "c", "me/c", X, True)
    with pytest.raises(InputError, match="already exists"):
        export_dataset(tmp_path / "c", "me/c", X, True)
    export_dataset(tmp_path / "c", "me/c", X[:1], False, overwrite=True)
    assert open_dataset(tmp_path / "c").meta.total_episodes == 1
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "keep.txt").write_text("not a dataset")
    with pytest.raises(InputError, match="only replaces a LeRobot dataset"):
        export_dataset(tmp_path / "d", "me/d", X, True, overwrite=True)


def test_episode_dataset_and_collate(manual):
    root, eps, ok = manual
    ds = EpisodeDataset(root)
    assert len(ds) == 5
    item = ds[1]
    assert item["positions"].shape == (20, 3) and not bool(item["label"]) and int(item["episode_index"]) == 1
    loader = torch.utils.data.DataLoader(ds, batch_size=3, collate_fn=collate_episodes)
    b = next(iter(loader))
    assert b["positions"].shape == (3, 20, 3) and b["mask"].sum(1).tolist() == [12, 20, 15]
    assert torch.equal(b["positions"][0, 12:], b["positions"][0, 11:12].expand(8, 3))  # edge padding
    assert b["label"].tolist() == ok[:3] and b["episode_index"].tolist() == [0, 1, 2]
    z = collate_episodes([ds[0], ds[1]], pad="zero")
    assert float(z["positions"][0, 12:].abs().sum()) == 0.0


# ------------------------------------------------------------------------------------------- shipped datasets


def _task(root: Path):
    from tlfsd_torch.geometry import Box
    from tlfsd_torch.tasks import Task

    side = json.loads((root / "tlfsd_task.json").read_text())
    b = side["obstacle_box"]
    return Task("hazard", [], [], {0: np.array(side["novel_starts"][0]), -1: np.array(side["goal"])},
                Box(b["center"], b["half_extents"], b["rotation"]), side["scale_m"]), side


def test_shipped_reaching_dataset_fits_and_avoids_the_obstacle():
    root = SHIPPED / "reaching_2d_obstacle"
    ds = _lerobot()("tlfsd_torch/reaching_2d_obstacle", root=root)
    assert ds.meta.total_episodes == 16 and ds.meta.fps == 30
    model, eps = fit_from_dataset(root, n_points=100, return_episodes=True)
    assert (len(eps.successful), len(eps.failed)) == (10, 6)
    task, side = _task(root)
    X = model.reproduce({0: torch.tensor(side["novel_starts"]), -1: torch.tensor(side["goal"])})
    assert all(task.is_clear(x.numpy()) for x in X)  # 20 of 20 novel starts miss the hidden box
    with pytest.warns(OneLabelWarning):
        only = fit_from_dataset(root, n_points=100, episodes=eps.successful_episodes)
    X0 = only.reproduce({0: torch.tensor(side["novel_starts"][0]), -1: torch.tensor(side["goal"])})
    assert not task.is_clear(X0.numpy())  # the successful-only mean goes through it (demos pass both sides)


def test_shipped_pushing_dataset_column_names():
    L = load_labelled_episodes(SHIPPED / "pushing_3d_drawer", columns=["tool.x", "tool.y", "tool.z"])
    assert (len(L.successful), len(L.failed), L.n_dims, L.fps) == (8, 6, 3, 20.0)
    task, _ = _task(SHIPPED / "pushing_3d_drawer")
    assert all(task.is_clear(X.numpy()) for X in L.successful)
    assert not any(task.is_clear(X.numpy()) for X in L.failed)


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_shipped_datasets_regenerate_bit_for_bit(tmp_path):
    env = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, str(SHIPPED / "generate.py"), "--out", str(tmp_path)], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    same_versions = (tmp_path / "GENERATED_WITH.json").read_text() == (SHIPPED / "GENERATED_WITH.json").read_text()
    for name in ("reaching_2d_obstacle", "pushing_3d_drawer"):
        new, old = _hashes(tmp_path / name), _hashes(SHIPPED / name)
        assert new.keys() == old.keys()
        if same_versions:  # the versions that wrote data/: every file identical
            assert new == old, f"{name}: regenerated files differ: {sorted(k for k in old if new.get(k) != old[k])}"
        else:  # other lerobot/pyarrow (e.g. 0.4.4): same content, key order and parquet metadata may differ
            a, b = load_labelled_episodes(tmp_path / name), load_labelled_episodes(SHIPPED / name)
            assert (a.successful_episodes, a.failed_episodes) == (b.successful_episodes, b.failed_episodes)
            assert all(torch.equal(x, y) for x, y in zip(a.successful + a.failed, b.successful + b.failed,
                                                         strict=True))
            for f in ("meta/info.json", "tlfsd_task.json"):
                assert json.loads((tmp_path / name / f).read_text()) == json.loads((SHIPPED / name / f).read_text())


def test_import_does_not_need_lerobot(fresh_imports):
    # a fresh interpreter (conftest's fresh_imports) after ``import tlfsd_torch, tlfsd_torch.datasets, tlfsd_torch.cli``
    modules = fresh_imports.modules_after("import tlfsd_torch.datasets, tlfsd_torch.cli")
    assert "lerobot" not in modules, "lerobot imported eagerly"
