"""Synthetic labelled-demonstration tasks with a hidden obstacle, and their success test (tests, benchmarks).

Outside the core: nothing in the core imports this package. Three families of tasks, all
generated with NumPy from a :class:`numpy.random.Generator` (float64, fully deterministic from a
seed), in 2-D or 3-D, in any unit (the start-goal chord ``|AB|`` is the task's
:attr:`Task.scale`, log-uniform from ``1e-2`` to ``1e3``), in a randomly rotated and translated
frame:

``"multimodal"`` (:func:`make_multimodal_task`, :mod:`.multimodal`)
    An oriented box straddles the chord ``A-B`` in its middle part. The 2-4 successful
    demonstrations go around it on at least two different sides (in 3-D, any two directions
    perpendicular to the chord at least 100 degrees apart); the 1-3 failed ones go through it
    (straight-ish, or a bump that is too small and clips it). Averaging the successful demos in
    time gives a curve through the box.
``"hazard"`` (:func:`make_hazard_task`, :mod:`.hazard`)
    All successful demos pass on one side of a hidden box that every failed demo enters. Variant
    ``"a"``: the failed demos start elsewhere (as in the TLFSD paper's Fig. 2a) and the
    reproduction starts near them. Variant ``"b"``: both sets start together at ``A``, the failed
    ones then veer into the hazard, which lies beside the successful path; the reproduction starts
    at ``A`` displaced towards the hazard. A method that follows the successful demos only, from
    there, usually clips the hazard (the generator makes sure that the successful mean, blended
    linearly onto the new start and goal, does so in most tasks).
``"near_miss"`` (:func:`make_near_miss_task`, :mod:`.near_miss`)
    Near misses. The successful demos follow one route, a narrow hop over a box that blocks the
    straight line, and all pass it on the inside of the hop's sharp bend with a small clearance
    (1-3 % of ``|AB|``), each at its own pace; the failed demos follow the same route a little too
    close and clip it. A path that cuts the bend, as a strongly smoothed one does, clips the box.
    Not in :data:`KINDS` (the default suite): ask for it by name (:data:`ALL_KINDS`).

Every demonstration looks like a person's (mouse or kinesthetic, :mod:`.demos`): its own number
of samples (60-200), a non-uniform speed along the path (a random monotone time warp blended with
a minimum-jerk profile), smooth noise (about 0.5-1.5 % of the scale) plus a little sensor noise,
and its own start and end near ``A`` and ``B``.

The success test of a reproduction ``X`` (``(T, n)``, a polyline) is :meth:`Task.is_good`
(:mod:`.task`): it misses the box (no point inside, no segment crossing it, checked exactly with
:mod:`tlfsd_torch.geometry`), stays within ``1.3 x`` the largest excursion of the successful
demos from their chord, and meets the task's start and goal constraints to ``1e-6 * scale``.

Every generated task has been checked (by resampling, with a bounded number of tries,
:mod:`.build`) to have: all successful demos clear of the box, all failed demos penetrating it,
start and goal outside it, and at least one *witness* reproduction (a successful demo blended
smoothly onto the new start and goal) that passes :meth:`Task.is_good`, so that every task can
be solved.

Files: :mod:`.task` (:class:`Task`, :func:`chord_excursion`), :mod:`.demos` (human-like demos),
:mod:`.build` (steps shared by the generators), :mod:`.multimodal`, :mod:`.hazard`,
:mod:`.near_miss`, :mod:`.suite` (:func:`make_task`, :func:`make_suite`), :mod:`.plot` (:func:`plot_task`).

>>> from tlfsd_torch.tasks import make_task
>>> task = make_task("hazard", seed=3, n=2)
>>> task.is_good(task.witness)
True
"""

from ..geometry import Box, random_rotation
from .hazard import make_hazard_task
from .multimodal import make_multimodal_task
from .near_miss import make_near_miss_task
from .plot import plot_task
from .suite import ALL_KINDS, KINDS, make_suite, make_task
from .task import Task, chord_excursion

__all__ = [
    "Box",
    "Task",
    "KINDS",
    "ALL_KINDS",
    "make_multimodal_task",
    "make_hazard_task",
    "make_near_miss_task",
    "make_task",
    "make_suite",
    "plot_task",
    "random_rotation",
    "chord_excursion",
]
