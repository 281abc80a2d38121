"""Tests of the synthetic task generators and their success test (tlfsd_torch.tasks)."""

from __future__ import annotations

import numpy as np
import pytest

from tlfsd_torch.errors import DimensionMismatchError, InputError
from tlfsd_torch.tasks import (
    KINDS,
    Task,
    chord_excursion,
    make_hazard_task,
    make_multimodal_task,
    make_suite,
    make_task,
    plot_task,
)


def _same_task(a: Task, b: Task) -> bool:
    if len(a.successful) != len(b.successful) or len(a.failed) != len(b.failed):
        return False
    pairs = list(zip(a.successful + a.failed, b.successful + b.failed, strict=True))
    pairs += [(a.constraints[k], b.constraints[k]) for k in (0, -1)]
    pairs += [(a.obstacle.center, b.obstacle.center), (a.obstacle.rotation, b.obstacle.rotation)]
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in pairs) and a.scale == b.scale


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [2, 3])
def test_deterministic_from_seed(kind, n):
    a, b = make_task(kind, 7, n), make_task(kind, 7, n)
    assert _same_task(a, b)
    c = make_task(kind, 8, n)
    assert not _same_task(a, c)
    # The rng-taking generators agree with make_task.
    gen = make_multimodal_task if kind == "multimodal" else make_hazard_task
    d = gen(np.random.default_rng(7), n, seed=7)
    assert _same_task(a, d)


def test_suite_is_reproducible_and_mixed():
    s1 = make_suite(4, seed=3)
    s2 = make_suite(4, seed=3)
    assert len(s1) == 8
    assert all(_same_task(a, b) for a, b in zip(s1, s2, strict=True))
    assert [t.kind for t in s1] == ["multimodal"] * 4 + ["hazard"] * 4
    assert [t.n for t in s1] == [2, 3, 2, 3] * 2
    # every task can be rebuilt alone from its own seed
    t = s1[5]
    assert _same_task(t, make_task(t.kind, t.seed, t.n))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [2, 3])
def test_sanity_properties(kind, n):
    """Per task of a 50-task suite: demos, labels, ends, a witness; multimodal: the straight line crosses the
    box and two successful demos pass it on clearly different sides; hazard: both variants, the follower
    clips the box on most tasks, and (2D) the successful demos all pass it on one side."""
    # each case builds its own 50 tasks (~6 s), so that pytest-xdist workers share the four suites out
    suite = make_suite(50, seed=2024 + n, kinds=(kind,), dims=(n,))
    variants = set()
    for task in suite:
        assert task.kind == kind and task.n == n
        assert 2 <= len(task.successful) <= 4 and 1 <= len(task.failed) <= 3
        lengths = [D.shape[0] for D in task.successful + task.failed]
        assert all(60 <= T <= 200 for T in lengths)
        assert all(D.shape[1] == n and D.dtype == np.float64 for D in task.successful + task.failed)
        assert 1e-2 <= task.scale <= 1e3
        for D in task.successful:
            assert task.is_clear(D), f"successful demo hits the box (seed {task.seed})"
        for D in task.failed:
            assert not task.is_clear(D), f"failed demo misses the box (seed {task.seed})"
            assert task.clearance(D) < 0
        sd = task.obstacle.signed_distance(np.stack([task.start, task.goal]))
        assert np.all(sd > 0)
        # demos start and end near A and B (the chord has length `scale`)
        ends = np.stack([D[0] for D in task.successful])
        assert np.max(np.linalg.norm(ends - ends.mean(0), axis=1)) < 0.1 * task.scale
        # the task is solvable
        assert task.witness is not None and task.is_good(task.witness)
        if kind == "multimodal":
            # the straight line between the constraints crosses the box
            line = np.linspace(task.start, task.goal, 100)
            assert not task.is_clear(line)
            assert _sides_differ(task), (task.seed, n)
        else:
            variants.add(task.info["variant"])
            # successful demos never touch the box (checked above), all on the same side of it
            assert n != 2 or _one_side(task), task.seed
    if kind == "hazard":
        assert variants == {"a", "b"}
        clip = np.mean([t.info["follower_clips"] for t in suite])
        assert clip > 0.6


def _sides_differ(task: Task) -> bool:
    """At least two successful demos pass the box on clearly different sides (multimodal tasks)."""
    a, b = task.successful[0][0], task.successful[0][-1]
    e = (b - a) / np.linalg.norm(b - a)
    dirs = []
    for D in task.successful:
        # direction of the demo's largest perpendicular offset from the chord A-B
        v = (D - a) - np.outer((D - a) @ e, e)
        k = np.argmax(np.linalg.norm(v, axis=1))
        dirs.append(v[k] / np.linalg.norm(v[k]))
    cos = np.array([[x @ y for y in dirs] for x in dirs])
    return cos.min() < np.cos(np.deg2rad(75))


def _one_side(task: Task) -> bool:
    """2D hazard tasks: all successful demos lie on the same side of the box."""
    c = task.obstacle.center
    a, b = task.successful[0][0], task.successful[0][-1]
    e = (b - a) / np.linalg.norm(b - a)
    nrm = np.array([-e[1], e[0]])
    # the side on which each demo passes: at its point nearest to the box centre
    sides = [np.sign((D[np.argmin(np.linalg.norm(D - c, axis=1))] - c) @ nrm) for D in task.successful]
    return len(set(sides)) == 1


def test_variant_argument():
    assert make_task("hazard", 1, 2, variant="a").info["variant"] == "a"
    assert make_task("hazard", 1, 3, variant="b").info["variant"] == "b"
    with pytest.raises(InputError):
        make_task("hazard", 1, 2, variant="c")
    with pytest.raises(ValueError):
        make_task("nope", 1, 2)
    with pytest.raises(ValueError):
        make_task("multimodal", 1, 4)


# ------------------------------------------------------------------ metrics


def test_excursion_of_straight_line_is_zero():
    task = make_task("multimodal", 0, 3)
    line = np.linspace(task.start, task.goal, 57)
    assert task.excursion(line) == pytest.approx(0.0, abs=1e-12 * task.scale)
    # a triangle with apex at height h has excursion h
    tri = np.array([[0.0, 0.0], [0.5, 0.3], [1.0, 0.0]])
    t2 = make_task("hazard", 0, 2)
    assert t2.excursion(tri) == pytest.approx(0.3)


def test_demo_excursion_and_envelope():
    task = make_task("hazard", 3, 2)
    env = task.demo_excursion()
    assert env == pytest.approx(max(task.excursion(D) for D in task.successful))
    assert all(task.within_envelope(D) for D in task.successful)
    line = np.linspace(task.start, task.goal, 100)
    assert task.within_envelope(line)
    # blow up the witness perpendicular to its chord: leaves the envelope
    W = task.witness
    chord = np.linspace(W[0], W[-1], W.shape[0])
    big = chord + 3.0 * (W - chord)
    assert not task.within_envelope(big)


def test_is_good_checks_constraints():
    task = make_task("multimodal", 4, 2)
    W = task.witness.copy()
    assert task.is_good(W)
    W2 = W.copy()
    W2[0] = W2[0] + 1e-5 * task.scale
    assert not task.is_good(W2)
    ev = task.evaluate(W)
    assert ev["good"] and ev["clear"] and ev["within"] and ev["constraints_met"]
    assert not task.evaluate(np.linspace(task.start, task.goal, 50))["clear"]


def test_metric_input_errors():
    task = make_task("multimodal", 0, 2)
    with pytest.raises(DimensionMismatchError):
        task.clearance(np.zeros((10, 3)))
    with pytest.raises(ValueError):
        task.is_clear(np.full((10, 2), np.nan))


# ------------------------------------------------------------------ scale equivariance


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [2, 3])
def test_scale_equivariance(kind, n):
    a = make_task(kind, 21, n, scale=1.0)
    b = make_task(kind, 21, n, scale=1000.0)
    assert a.scale == 1.0 and b.scale == 1000.0
    for X, Y in zip(a.successful + a.failed, b.successful + b.failed, strict=True):
        np.testing.assert_allclose(Y, 1000.0 * X, rtol=1e-12, atol=1e-12 * 1000.0)
    np.testing.assert_allclose(b.start, 1000.0 * a.start, rtol=1e-12)
    np.testing.assert_allclose(b.obstacle.half_extents, 1000.0 * a.obstacle.half_extents, rtol=1e-12)
    np.testing.assert_allclose(b.obstacle.rotation, a.obstacle.rotation, atol=1e-15)
    assert b.demo_excursion() == pytest.approx(1000.0 * a.demo_excursion(), rel=1e-12)
    assert b.clearance(b.witness) == pytest.approx(1000.0 * a.clearance(a.witness), rel=1e-9)


def test_plot_task_runs(tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for kind, n in [("multimodal", 2), ("hazard", 3)]:
        task = make_task(kind, 1, n)
        ax = plot_task(task, {"witness": task.witness, "line": np.linspace(task.start, task.goal, 20)})
        ax.figure.savefig(tmp_path / f"{kind}{n}.png")
        plt.close(ax.figure)
        assert (tmp_path / f"{kind}{n}.png").stat().st_size > 1000


# ------------------------------------------------------------------ determinism (pinned before the split)

# Computed with the generators as they were in tlfsd_torch/tasks.py (main 42ac660), before they moved
# to tlfsd_torch.tasks: the first 2 tasks per family of ``make_suite(2, seed=12345)`` (the suite
# of ``benchmarks/heldout.py --seed 12345``), then make_task("multimodal", 7, 3),
# make_task("hazard", 1, 2, variant="a"), make_task("hazard", 0, 2) (10 attempts) and
# make_task("hazard", 2, 3) (8 attempts). Lengths, attempt counts and rejection counts pin every
# accept/reject decision of the generators; the coordinates pin the random stream.
MULTIMODAL_INFO = ["box_sides", "box_phase", "noise", "start_offset", "goal_offset", "witness_fade", "attempts",
                   "rotation", "translation"]  # info keys, in insertion order
HAZARD_INFO = ["variant", "box_sides", "box_phase", "gap", "start_displacement", "successful_amplitude", "noise",
               "follower_clips", "witness_fade", "attempts", "rejected", "rotation", "translation"]
PINNED = [
    {
        'kind': 'multimodal',
        'n': 2,
        'seed': 1501552845,
        'lengths': [[170, 149, 185], [152, 123]],
        'attempts': 1,
        'rejected': [],
        'info_keys': MULTIMODAL_INFO,
        'variant': None,
        'scale': 41.93373347266487,
        'start': [-186.7480812387239, -20.12020488324383],
        'goal': [-221.05158146461304, -35.37926134063741],
        'center': [-197.3497599298513, -26.577908254317315],
        'half': [4.170427256967533, 3.4245638595107706],
        'succ0_7': [-181.48753307402202, -20.484803544043203],
        'fail_last_m5': [-219.25690751699926, -35.18659490635704],
        'witness_mid': [-200.51372115182042, -36.84511382212146],
    },
    {
        'kind': 'multimodal',
        'n': 3,
        'seed': 488200390,
        'lengths': [[157, 112, 120], [159]],
        'attempts': 1,
        'rejected': [],
        'info_keys': MULTIMODAL_INFO,
        'variant': None,
        'scale': 0.013120311167607404,
        'start': [0.003870352842248465, 0.02270853637278311, 0.06230276450886369],
        'goal': [0.0084334156759405, 0.03088341064986072, 0.05311293399425455],
        'center': [0.0053073642951143645, 0.02558355872479057, 0.0577772664471156],
        'half': [0.0007852145842178801, 0.0015965441761798375, 0.0019172512047054065],
        'succ0_7': [0.004270832987454835, 0.022984804002423576, 0.06213929597491418],
        'fail_last_m5': [0.00848311066223504, 0.030771694065976792, 0.052974963682587375],
        'witness_mid': [0.006060991897425563, 0.027831577954738715, 0.05848431069652432],
    },
    {
        'kind': 'hazard',
        'n': 2,
        'seed': 1587363454,
        'lengths': [[157, 111, 130], [143, 106, 145]],
        'attempts': 1,
        'rejected': [],
        'info_keys': HAZARD_INFO,
        'variant': 'b',
        'scale': 849.4231908239411,
        'start': [3684.0483563585185, -2362.603119707442],
        'goal': [2857.4676932250304, -2127.79007812389],
        'center': [3319.4576287423483, -2165.5808873051824],
        'half': [116.13667481589717, 119.09496376002784],
        'succ0_7': [3677.6424702439394, -2263.9864985956774],
        'fail_last_m5': [2862.0336879287743, -2106.1634846801985],
        'witness_mid': [3320.229017530401, -1987.4468669137818],
    },
    {
        'kind': 'hazard',
        'n': 3,
        'seed': 1025959050,
        'lengths': [[110, 127], [182, 126]],
        'attempts': 1,
        'rejected': [],
        'info_keys': HAZARD_INFO,
        'variant': 'a',
        'scale': 0.0491120607373588,
        'start': [0.064938649277245, -0.2502100211304245, -0.2085125298764512],
        'goal': [0.08617606026343996, -0.28969562115538855, -0.20173026777529987],
        'center': [0.07132320913323767, -0.2586445572279972, -0.2050582313813757],
        'half': [0.0064076457535654765, 0.005020428009248191, 0.003774492954437638],
        'succ0_7': [0.06868738601156787, -0.2452702006147214, -0.2106210776917384],
        'fail_last_m5': [0.08490318821084744, -0.28868975080716186, -0.2013919975594789],
        'witness_mid': [0.08323256333380455, -0.2648502307045521, -0.2062071357789609],
    },
    {
        'kind': 'multimodal',
        'n': 3,
        'seed': 7,
        'lengths': [[148, 114, 122, 158], [95, 111]],
        'attempts': 1,
        'rejected': [],
        'info_keys': MULTIMODAL_INFO,
        'variant': None,
        'scale': 625.27964424535,
        'start': [2840.948924043796, 562.4350517607975, 505.2638478842412],
        'goal': [3362.1151126834075, 390.6857566435142, 765.7321171138464],
        'center': [3076.347767834386, 492.0924217247592, 657.7378024253752],
        'half': [87.36493484049495, 79.76602945653984, 45.34572937614872],
        'succ0_7': [2840.699537692903, 598.3200003629078, 523.4467316703672],
        'fail_last_m5': [3359.240439113846, 400.42089294378417, 768.7724938338238],
        'witness_mid': [3055.0438310560553, 345.2677840777393, 635.3255651505759],
    },
    {
        'kind': 'hazard',
        'n': 2,
        'seed': 1,
        'lengths': [[77, 123, 147], [110, 152]],
        'attempts': 1,
        'rejected': [],
        'info_keys': HAZARD_INFO,
        'variant': 'a',
        'scale': 88.74855397538724,
        'start': [275.268807478241, 62.36917508958665],
        'goal': [318.76419568788924, 134.16190371070562],
        'center': [303.52468927654445, 92.18239778036173],
        'half': [6.971510731886311, 11.017862529280041],
        'succ0_7': [288.241115989198, 52.74102744876994],
        'fail_last_m5': [316.71836081660894, 132.20284139612153],
        'witness_mid': [319.2875694264795, 87.20336636103755],
    },
    {
        'kind': 'hazard',
        'n': 2,
        'seed': 0,
        'lengths': [[176, 158], [154, 170, 150]],
        'attempts': 10,
        'rejected': [('follower_misses', 7), ('box_near_start', 2)],
        'info_keys': HAZARD_INFO,
        'variant': 'b',
        'scale': 91.77624506616263,
        'start': [-423.76257056897566, 137.19186910946567],
        'goal': [-334.79946872393344, 164.2075881742985],
        'center': [-386.48813821956185, 143.42669767558345],
        'half': [10.274427129441683, 10.67676142309556],
        'succ0_7': [-421.53225930770657, 131.88446709967533],
        'fail_last_m5': [-335.7399500358761, 166.92423852195913],
        'witness_mid': [-371.0270380126399, 131.55472502711254],
    },
    {
        'kind': 'hazard',
        'n': 3,
        'seed': 2,
        'lengths': [[97, 97, 64, 96], [156, 191]],
        'attempts': 8,
        'rejected': [('no_witness', 2), ('box_near_start', 3), ('follower_misses', 2)],
        'info_keys': HAZARD_INFO,
        'variant': 'b',
        'scale': 6.23744941871518,
        'start': [-9.950133170763774, 1.5534553852476298, -17.63260365154568],
        'goal': [-7.165342672541837, -3.386866157034669, -20.24519395407336],
        'center': [-8.642118465795331, 0.6774100762777487, -18.537855163576932],
        'half': [0.563747157418194, 0.6535115702270928, 0.42178509266422676],
        'succ0_7': [-10.34066214750718, 1.0914306658287782, -17.792773156296903],
        'fail_last_m5': [-7.071801499208922, -3.3927442948266675, -20.231353701044885],
        'witness_mid': [-9.773854231915092, -1.555378601130426, -19.363023039277934],
    },
]


def _pin_of(t: Task) -> dict:
    return {
        "kind": t.kind, "n": t.n, "seed": int(t.seed),
        "lengths": [[D.shape[0] for D in t.successful], [D.shape[0] for D in t.failed]],
        "attempts": t.info["attempts"], "rejected": list(t.info.get("rejected", {}).items()),
        "info_keys": list(t.info), "variant": t.info.get("variant"),
        "scale": float(t.scale),
        "start": t.start.tolist(), "goal": t.goal.tolist(),
        "center": t.obstacle.center.tolist(), "half": t.obstacle.half_extents.tolist(),
        "succ0_7": t.successful[0][7].tolist(), "fail_last_m5": t.failed[-1][-5].tolist(),
        "witness_mid": t.witness[t.witness.shape[0] // 2].tolist(),
    }


def test_generated_tasks_match_pinned_values():
    tasks = make_suite(2, seed=12345) + [make_task("multimodal", 7, 3), make_task("hazard", 1, 2, variant="a"),
                                         make_task("hazard", 0, 2), make_task("hazard", 2, 3)]
    assert len(tasks) == len(PINNED)
    for task, want in zip(tasks, PINNED, strict=True):
        got = _pin_of(task)
        for key, value in want.items():
            if isinstance(value, list) and value and isinstance(value[0], float):
                assert got[key] == pytest.approx(value, rel=1e-12, abs=1e-12 * task.scale), (task.seed, key)
            elif isinstance(value, float):
                assert got[key] == pytest.approx(value, rel=1e-12), (task.seed, key)
            else:
                assert got[key] == value, (task.seed, key)


def test_chord_excursion():
    X = np.array([[0.0, 0.0], [0.5, 0.3], [1.0, 0.0]])
    assert chord_excursion(X) == pytest.approx(0.3)
    assert chord_excursion(np.array([[1.0, 1.0], [2.0, 1.0], [1.0, 1.0]])) == pytest.approx(1.0)  # closed: from X[0]
    task = make_task("hazard", 3, 2)
    assert task.demo_excursion() == max(chord_excursion(D) for D in task.successful)
