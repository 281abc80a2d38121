"""LeRobot datasets (v3.0 format): load labelled episodes for :class:`~tlfsd_torch.TLFSD`, export new ones.

Everything goes through the real ``lerobot`` package (:class:`lerobot.datasets.lerobot_dataset.LeRobotDataset`),
imported lazily: ``import tlfsd_torch`` never needs it; the functions here raise an :class:`ImportError`
naming the ``lerobot`` extra when it is missing. Tested with lerobot 0.7.1 (Python 3.12) and 0.4.4
(Python 3.11); see ``data/README.md``.

Loading (:func:`load_labelled_episodes`) reads every needed column of the whole dataset in one bulk
read (``hf_dataset.select_columns([...]).with_format("torch")``) and slices it per episode with
``meta.episodes["dataset_from_index"/"dataset_to_index"]``; it never indexes ``ds[i]`` frame by frame
(that is ~40x slower and decodes every feature of every frame).

>>> eps = load_labelled_episodes("data/reaching_2d_obstacle")             # doctest: +SKIP
>>> model = TLFSD(n_points=100).fit(eps.successful, eps.failed)               # doctest: +SKIP
>>> model = fit_from_dataset("data/pushing_3d_drawer", columns=slice(0, 3))  # doctest: +SKIP
>>> export_dataset("out/repro", "me/repro", [X1, X2], [True, False], fps=30)  # doctest: +SKIP

Dtypes: positions are returned in the library's float64 (exactly the stored float32 values); the
exporter stores float32, so a float64 trajectory comes back rounded to float32 (relative error
<= 6e-8), and a float32 one comes back bit for bit.

Label rules (``label=`` of the loader): an episode is *successful* or *failed* (or skipped):

- ``"auto"`` (default) or a feature name such as ``"next.success"``: :class:`FeatureLabel`, the
  episode is successful when the per-frame feature is true on any frame (LeRobot's convention for
  ``next.success``);
- :class:`TaskLabel`: by the episode's task strings (regular expressions or exact strings);
- :class:`EpisodeLabel` or a ``{episode_index: bool}`` mapping: by episode index;
- a callable ``f(record: EpisodeRecord) -> bool | None`` (``None`` skips the episode).

Exported layout (:func:`export_dataset`), per frame ``t`` of an episode with positions ``X`` ``(T, n)``:

- ``observation.state`` ``(n,)`` float32: ``X[t]``;
- ``action`` ``(n,)`` float32: the next target ``X[t + 1]`` (the last frame repeats ``X[T - 1]``);
- ``next.success`` ``(1,)`` bool: the episode's label, on the last frame only
  (``success_frames="last"``, LeRobot's convention: success is reached at the end) or on every
  frame (``"all"``); false throughout for a failed episode. The loader's ``any()`` rule reads
  either back;
- ``next.done`` ``(1,)`` bool: true on the last frame;
- ``observation.joints`` ``(J,)`` float32 (``joints_feature``), when ``joints`` is given;
- ``timestamp = frame_index / fps`` (seconds), written by lerobot; the task string.

Modules:

:mod:`.load`
    :func:`open_dataset`, :func:`load_labelled_episodes` (:class:`LabelledEpisodes`), :func:`fit_from_dataset`.
:mod:`.frames`
    The loader's one bulk read of the columns and its per-episode table.
:mod:`.labels`
    The label rules (:class:`LabelRule` and its subclasses).
:mod:`.columns`
    Column selection (:func:`parse_columns`) and entry names.
:mod:`.torch_data`
    :class:`EpisodeDataset` and :func:`collate_episodes`.
:mod:`.export`
    :func:`export_dataset`.
:mod:`.lerobot_compat`
    The lazy, version-tolerant lerobot import and the context managers that keep an export quiet and lean.
:mod:`.errors`
    The exceptions and warnings.
"""

from .columns import parse_columns
from .errors import (
    ColumnSelectionError,
    DatasetError,
    DatasetNotFoundError,
    DatasetWarning,
    EpisodeSelectionError,
    MissingFeatureError,
    MissingLabelError,
    NoEpisodesError,
    NoLabelSourceError,
    OneLabelWarning,
)
from .export import default_names, export_dataset
from .labels import CallableLabel, EpisodeLabel, EpisodeRecord, FeatureLabel, LabelRule, TaskLabel
from .lerobot_compat import LEROBOT_HINT as LEROBOT_HINT
from .load import LabelledEpisodes, fit_from_dataset, load_labelled_episodes, open_dataset
from .torch_data import EpisodeDataset, collate_episodes

__all__ = [
    "DatasetError",
    "DatasetNotFoundError",
    "MissingFeatureError",
    "ColumnSelectionError",
    "NoLabelSourceError",
    "EpisodeSelectionError",
    "NoEpisodesError",
    "MissingLabelError",
    "DatasetWarning",
    "OneLabelWarning",
    "EpisodeRecord",
    "LabelRule",
    "FeatureLabel",
    "TaskLabel",
    "EpisodeLabel",
    "CallableLabel",
    "LabelledEpisodes",
    "load_labelled_episodes",
    "fit_from_dataset",
    "EpisodeDataset",
    "collate_episodes",
    "export_dataset",
    "open_dataset",
    "parse_columns",
    "default_names",
]
