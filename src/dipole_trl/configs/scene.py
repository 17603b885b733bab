"""``Scene``: what a benchmark episode is played in, as one value (no torch).

A scene is the suite and task, the randomization level and split, a zero-shot or layout
variant, the observation sizes and the seed of the episode stream, plus the suite's own
options. The command line derives it once
(:attr:`~dipole_trl.configs.run.TrainConfig.scene`) and passes it whole to the envs
(``make_env(scene)``), to the demonstration store
(:func:`~dipole_trl.data.demos.ensure_demonstrations`,
:func:`~dipole_trl.data.generate.generate`) and to the evaluation
(:func:`~dipole_trl.evaluation.make_cases`,
:func:`~dipole_trl.evaluation.batched_env.make_eval_env`)::

    Scene
      suite        "tabletop" | "metaworld" | "libero"     from the task's name
      task         "close_box", "metaworld/box-close", "libero/alphabet_soup", ...
      level        "L0" | "L1" | "L2"                      (paper Table S2)
      split        "iid" | "ood"                           training / held-out pools
      variant      None | "shuffled" | ...                 the suite checks the name
      image_size   H = W of the RGB-D frames, pixels
      num_points   N points of the point cloud (0: none)
      seed         the episode stream (a run's demonstrations: its seed)
      options      ((name, value), ...) sorted             the suite's own options

**A suite's own options** live in ``options`` and nowhere else: a new suite (a fourth
one) declares the options it takes on its simulator class, ``SCENE_OPTIONS = {"name":
default, ...}``, and accepts them as keyword arguments of its constructor;
``make_env(scene)`` passes the scene's options to it and refuses a name the suite does
not declare. Nothing between the command line and the simulator names them: the
demonstration store records them in the dataset's metadata (and in its directory name,
so that data of other options never mix) and the evaluation hands them to its envs. Its
task prefix joins :data:`SUITES`. Values are JSON scalars (``str``, ``int``, ``float``,
``bool``, ``None``), so that a scene is hashable and round-trips through JSON.

This module imports the standard library only: tools read, check and print a scene
without torch or a simulator. The task's name is checked by the envs (it needs them).

Examples:
    >>> import json
    >>> from dipole_trl.configs.scene import Scene
    >>> scene = Scene("pick_soup", level="L1", variant="shuffled", image_size=64, num_points=256)
    >>> scene.suite, scene.split, scene.seed
    ('tabletop', 'iid', 42)
    >>> Scene.from_dict(json.loads(json.dumps(scene.to_dict()))) == scene
    True
    >>> scene.replace(split="ood").split
    'ood'
    >>> Scene("close_box", level="L3")
    Traceback (most recent call last):
    ...
    ValueError: Scene.level: got 'L3', expected one of ('L0', 'L1', 'L2')
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["LEVELS", "SPLITS", "SUITES", "Scene", "SceneOptions", "suite_of"]

#: Randomization levels (paper Table S2); the envs hold what each draws.
LEVELS: tuple[str, ...] = ("L0", "L1", "L2")
#: ``"iid"``: the training pools of every randomized factor; ``"ood"``: the held-out ones.
SPLITS: tuple[str, ...] = ("iid", "ood")
#: Suite name -> the prefix of its task names (the tabletop's tasks have none).
SUITES: dict[str, str] = {"metaworld": "metaworld/", "libero": "libero/", "tabletop": ""}
#: A suite's own options: ``((name, value), ...)``, sorted by name, JSON scalars.
SceneOptions = tuple[tuple[str, Any], ...]

_SCALARS = (str, int, float, bool, type(None))


def suite_of(task: str) -> str:
    """The suite of a task name, from its prefix.

    Examples:
        >>> suite_of("metaworld/box-close"), suite_of("close_box")
        ('metaworld', 'tabletop')
    """
    return next(name for name, prefix in SUITES.items() if task.startswith(prefix))


def _options(value: Any) -> SceneOptions:
    """``value`` (a mapping or pairs) as sorted ``(name, scalar)`` pairs; refuses the rest."""
    pairs = list(value.items()) if isinstance(value, Mapping) else list(value)
    out: dict[str, Any] = {}
    for pair in pairs:
        if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and isinstance(pair[0], str)):
            raise ValueError(f"Scene.options: got {pair!r}, expected (name, value) pairs")
        name, item = pair
        if not isinstance(item, _SCALARS):
            raise ValueError(
                f"Scene.options[{name!r}]: got {item!r}, expected a JSON scalar "
                "(str, int, float, bool or None)"
            )
        if name in out:
            raise ValueError(f"Scene.options: {name!r} given twice")
        out[name] = item
    return tuple(sorted(out.items()))


@dataclass(frozen=True)
class Scene:
    """The scene of a benchmark cell: task, level, split, variant, sizes, seed, options.

    Frozen and hashable; every field is checked on construction (a bad value raises
    ``ValueError`` naming the field).

    Args:
        task: a task of :func:`dipole_trl.envs.make_env` (``"close_box"``,
            ``"metaworld/<name>"``, ``"libero/<suite>/<task>"``); its suite follows from it.

    Keyword Args:
        level: ``"L0"`` (placement only), ``"L1"`` (+ materials, table yaw) or ``"L2"``
            (+ camera pose).
        split: ``"iid"`` (training pools) or ``"ood"`` (held-out pools).
        variant: a zero-shot or layout variant the suite accepts, or ``None``.
        image_size: side ``H = W`` of the square RGB-D frames, pixels (paper: 256).
        num_points: ``N`` points of ``("observation", "point_cloud")`` (paper: 4,096;
            0: no point cloud).
        seed: the episode stream (>= 0): a run's demonstrations are episodes ``0 ..``
            of stream ``seed``, its evaluation those of ``eval_stream(seed)``
            (:mod:`dipole_trl.evaluation.suite`).
        options: the suite's own options, a mapping or ``(name, value)`` pairs of JSON
            scalars; stored sorted by name (module docstring: how a suite declares them).

    Examples:
        >>> scene = Scene("close_box", options={"b": 1, "a": "x"})
        >>> scene.options, hash(scene) == hash(Scene("close_box", options=[("a", "x"), ("b", 1)]))
        ((('a', 'x'), ('b', 1)), True)
        >>> Scene("close_box", image_size=0)
        Traceback (most recent call last):
        ...
        ValueError: Scene.image_size: got 0, expected an integer >= 1
    """

    task: str
    level: str = "L0"
    split: str = "iid"
    variant: str | None = None
    image_size: int = 256
    num_points: int = 4096
    seed: int = 42
    options: SceneOptions = ()

    def __post_init__(self) -> None:
        if not (isinstance(self.task, str) and self.task):
            raise ValueError(f"Scene.task: got {self.task!r}, expected a task name")
        if self.level not in LEVELS:
            raise ValueError(f"Scene.level: got {self.level!r}, expected one of {LEVELS}")
        if self.split not in SPLITS:
            raise ValueError(f"Scene.split: got {self.split!r}, expected one of {SPLITS}")
        if self.variant is not None and not (isinstance(self.variant, str) and self.variant):
            raise ValueError(f"Scene.variant: got {self.variant!r}, expected a name or None")
        for name, low in (("image_size", 1), ("num_points", 0), ("seed", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"Scene.{name}: got {value!r}, expected an integer >= {low}")
        object.__setattr__(self, "options", _options(self.options))

    @property
    def suite(self) -> str:
        """The suite of :attr:`task` (:data:`SUITES`): ``"tabletop"``, ``"metaworld"``, ..."""
        return suite_of(self.task)

    def replace(self, **changes: Any) -> Scene:
        """A copy with ``changes`` (checked like the constructor; an unknown name is refused)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"Scene: unknown field {unknown[0]!r}; fields are {self.field_names()}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def field_names(cls) -> list[str]:
        """The fields, in order."""
        return [f.name for f in dataclasses.fields(cls)]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-safe dict: the fields (``options`` as a dict) and the derived ``suite``."""
        out = {f: getattr(self, f) for f in self.field_names()}
        return {"suite": self.suite, **out, "options": dict(self.options)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scene:
        """The scene of :meth:`to_dict` (``suite`` optional, checked against the task).

        Raises:
            ValueError: an unknown key, a missing ``task``, a ``suite`` that is not the
                task's, or a field's bad value (each named).
        """
        fields = cls.field_names()
        unknown = sorted(set(data) - set(fields) - {"suite"})
        if unknown:
            raise ValueError(f"Scene: unknown field {unknown[0]!r}; fields are {fields}")
        if "task" not in data:
            raise ValueError("Scene.task: missing, expected a task name")
        scene = cls(**{k: v for k, v in data.items() if k != "suite"})
        if "suite" in data and data["suite"] != scene.suite:
            raise ValueError(
                f"Scene.suite: got {data['suite']!r}, but task {scene.task!r} is of suite "
                f"{scene.suite!r}"
            )
        return scene
