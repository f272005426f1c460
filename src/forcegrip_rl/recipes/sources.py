"""Policy sources: what drives the hand in ``play`` and ``view``, behind one interface.

- :class:`CheckpointSource`: a training checkpoint (file or run directory); the env is the run's
  own, in the curriculum phase of its last trained epoch; the deterministic action.
- :class:`OnnxSource`: an exported ``.onnx`` policy (its ``.onnx.json`` layout gives the
  observation frame and ``f_max``), run with onnxruntime on the CPU; an ML-Agents file's degrees
  become our action as the Unity demo applies them (its :class:`~forcegrip_rl.deploy.DemoContract`).
- :class:`ScriptedSource`: the scripted feedback controller (:class:`forcegrip_rl.control.GripController`,
  no learning) regulating the measured grip to ``f_max * u``: works before any training.

:func:`load_source` picks one from a path (or the word ``scripted``). A source builds its env
(:meth:`PolicySource.make_env`), writes ``"action"`` into the env's tensordict (``source(td)``) and is
told which worlds started new episodes (:meth:`PolicySource.reset`), so a source with memory can
restart them.
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from forcegrip_rl.control import GripController, GripControllerConfig
from forcegrip_rl.deploy import FRAMES, DemoContract
from forcegrip_rl.envs import EnvConfig, ForceGripTransformedEnv, make_env
from forcegrip_rl.recipes.config import ConfigError
from forcegrip_rl.recipes.trained import checkpoint_env, env_config, load_agent
from forcegrip_rl.runs import CheckpointError, load_checkpoint
from forcegrip_rl.sim.objects import load_mesh_file

__all__ = [
    "OBJECTS",
    "SCRIPTED",
    "CheckpointSource",
    "OnnxSource",
    "PolicySource",
    "ScriptedSource",
    "load_source",
    "object_overrides",
]

SCRIPTED = "scripted"
"""The ``--policy`` value that selects :class:`ScriptedSource`."""

OBJECTS = ("random", "sphere", "box", "cylinder", "can")
"""Object choices of ``play`` and ``view``: the training mix, one primitive, or the upright can."""
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf", ".xyz")
"""Mesh files ``play --object PATH`` reads (with trimesh; metres); a file of points only stands for
their convex hull."""


def mesh_object_overrides(path: str | Path) -> dict[str, Any]:
    """``ObjectConfig`` fields that make the mesh file ``path`` (metres) every world's object: the
    file, and its convex hull when the surface is not closed or the file holds points only (said in a
    note); a clear error for a missing or unreadable file, an empty mesh, or one larger than 50 cm (a
    file in mm, most likely)."""
    from forcegrip_rl.runs import notice

    try:
        mesh = load_mesh_file(path)
    except ValueError as err:
        raise ConfigError(f"--object {err}") from None
    hull = not mesh.is_watertight
    if hull:
        notice(f"{Path(path).name} is not a closed surface: using its convex hull")
    elif "forcegrip_points" in mesh.metadata:
        notice(
            f"{Path(path).name} holds {mesh.metadata['forcegrip_points']} points and no surface: using their convex hull"
        )
    return {"types": ["mesh"], "mesh_file": str(path), "mesh_convex_hull": hull}


def object_overrides(obj: str) -> dict[str, Any]:
    """``EnvConfig`` overrides that give every world the object ``obj``: one of :data:`OBJECTS`, or
    a mesh file (:data:`MESH_SUFFIXES`, metres) simulated as a mesh object."""
    if Path(obj).suffix.lower() in MESH_SUFFIXES:
        return {"sim": {"object": mesh_object_overrides(obj)}}
    if obj not in OBJECTS:
        raise ConfigError(f"--object must be one of {OBJECTS} or a mesh file ({', '.join(MESH_SUFFIXES)}), got {obj!r}")
    if obj == "can":
        return {"object_shape": "can"}
    if obj == "random":
        return {}
    return {"sim": {"object": {"types": [obj]}}}


class PolicySource(ABC):
    """A policy that drives the env's worlds. Subclasses set :attr:`info` and :attr:`label` and
    implement :meth:`env_config` and :meth:`__call__`."""

    info: dict[str, Any]
    """What the source is, for summaries: e.g. ``{"checkpoint": path, "epoch": 290}``."""
    label: str
    """Short human-readable name, for titles."""

    @abstractmethod
    def env_config(self, overrides: Mapping[str, Any]) -> EnvConfig:
        """The ``EnvConfig`` this policy runs in, with the table ``overrides`` applied (checked)."""

    @property
    def decision_hz(self) -> float:
        """Decisions per second of simulated time in this policy's env (``1 / decision_dt``)."""
        return 1.0 / self.env_config({}).sim.decision_dt

    def make_env(
        self, overrides: Mapping[str, Any], num_envs: int, device: torch.device, seed: int
    ) -> ForceGripTransformedEnv:
        """The env this policy runs in (:meth:`env_config` of ``overrides``)."""
        return make_env(self.env_config(overrides), num_envs, device, seed)

    @abstractmethod
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        """Write ``"action"`` (N, 23) for the observation ``td`` and return ``td``."""

    def reset(self, mask: torch.Tensor) -> None:
        """Worlds ``mask`` (N,) bool started new episodes since the last call (memoryless: nothing to do)."""


class CheckpointSource(PolicySource):
    """A training checkpoint's deterministic policy (tanh of the Gaussian mean)."""

    def __init__(self, path: str | Path, device: torch.device):
        self.ckpt = load_checkpoint(path)
        self.cfg, self.agent = load_agent(self.ckpt, device)
        self.info = {"checkpoint": self.ckpt["path"], "epoch": self.ckpt["epoch"]}
        self.label = f"checkpoint epoch {self.ckpt['epoch']}"

    def env_config(self, overrides):
        return env_config(self.cfg.env, overrides)

    def make_env(self, overrides, num_envs, device, seed):  # in the phase of its last trained epoch
        return checkpoint_env(self.cfg, self.ckpt, num_envs, device, seed, overrides)

    def __call__(self, td):
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.agent.policy(td)


class OnnxSource(PolicySource):
    """An exported ONNX policy (reads ``"observation_flat"``, writes ``"action"``), onnxruntime on the CPU.

    Args:
        path: the ``.onnx`` file; its layout ``<path>.json`` (written by the export) gives the frame and
            the run's env and physics (a layout without them: the defaults, and an ML-Agents
            contract's step settings).
        frame: observation frame ("unity" or "ovr") of a file without a layout; must agree with it otherwise.
    """

    def __init__(self, path: str | Path, frame: str | None = None):
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise ImportError(
                f"playing an ONNX policy needs onnxruntime: pip install 'forcegrip-rl[export]' ({err})"
            ) from err
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"ONNX policy {path} does not exist")
        layout_path = path.with_suffix(path.suffix + ".json")
        self._contract, self._output = None, None  # output None: the file's first output
        if layout_path.is_file():
            try:
                layout = json.loads(layout_path.read_text())
                layout["frame"] = layout["input"]["frame"]
                if layout.get("format") == "mlagents":
                    self._contract, self._output = DemoContract(**layout["contract"]), [layout["output"]["name"]]
            except (ValueError, KeyError, TypeError) as err:
                raise CheckpointError(f"{layout_path} is not an export layout file ({err!r})") from None
            if frame is not None and frame != layout["frame"]:
                raise ConfigError(f"--frame {frame} contradicts {layout_path} (frame {layout['frame']!r})")
        elif frame is None:
            raise ConfigError(f"{layout_path} is missing: pass --frame (unity or ovr) for this ONNX policy")
        else:
            layout = {"frame": frame}
        if layout["frame"] not in FRAMES:
            raise ConfigError(f"unknown observation frame {layout['frame']!r} (one of {FRAMES})")
        try:
            self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as err:  # noqa: BLE001 (onnxruntime raises its own Exception subclasses)
            raise CheckpointError(f"cannot load ONNX policy {path}: {err}") from None
        self._input = self.session.get_inputs()[0].name
        self.layout = layout
        self.info = {"onnx": str(path), "epoch": layout.get("epoch")}
        self.label = f"ONNX {path.name}"

    def env_config(self, overrides):
        frame = {"flat_observation": True, "flat_frame": self.layout["frame"]}
        if "env" in self.layout:  # the run's env and physics, as the export wrote them
            try:
                base = EnvConfig.from_dict(self.layout["env"])
            except ValueError as err:
                raise CheckpointError(f"the layout file's env table is not an env config: {err}") from None
            return env_config(EnvConfig.from_dict(frame, base), overrides)
        # a layout written before the export kept the env: the defaults and what the layout says
        env_cfg = dict(frame)
        if "f_max_kgf" in self.layout:
            env_cfg["f_max"] = self.layout["f_max_kgf"]
        if "contract" in self.layout:  # the simulator settings an ML-Agents file's actions are scaled for
            c = self.layout["contract"]
            env_cfg["sim"] = {
                "max_delta_deg": c["max_delta_deg"],
                "physics_dt": c["physics_dt"],
                "substeps": c["substeps"],
                "force_cap": c["force_cap_n"],
            }
        return env_config(EnvConfig.from_dict(env_cfg), overrides)

    def __call__(self, td):
        obs = td.get("observation_flat")
        action = torch.from_numpy(self.session.run(self._output, {self._input: obs.detach().cpu().numpy()})[0])
        td.set("action", (action if self._contract is None else self._contract.sim_action(action)).to(obs.device))
        return td


class ScriptedSource(PolicySource):
    """The scripted grip controller: closes the digits and regulates the measured grip [kgf] to
    ``f_max * u`` of the observed trigger u, in the default env (``EnvConfig`` with the overrides)."""

    def __init__(self, cfg: GripControllerConfig | None = None):
        self.cfg = cfg or GripControllerConfig()
        self.info = {"scripted": "GripController"}
        self.label = "scripted grip controller"
        self._controller: GripController | None = None

    def env_config(self, overrides):
        return env_config(EnvConfig(), overrides)

    def make_env(self, overrides, num_envs, device, seed):
        env = super().make_env(overrides, num_envs, device, seed)
        self._controller = GripController(self.cfg, num_envs, env.device)
        self._sim = env.base_env.sim
        self._f_max = env.config.f_max
        return env

    def __call__(self, td):
        if self._controller is None:
            raise RuntimeError("ScriptedSource drives the env of its make_env(); call that first")
        target = self._f_max * td.get("trigger").reshape(-1)
        td.set("action", self._controller.act(self._sim, target))
        return td

    def reset(self, mask):
        if self._controller is not None:
            self._controller.reset(mask.reshape(-1))


def load_source(policy: str | Path, device: torch.device, frame: str | None = None) -> PolicySource:
    """The source for ``policy``: ``"scripted"`` (:class:`ScriptedSource`), an ``.onnx`` file
    (``frame`` for one without its layout file), or a checkpoint file or run directory."""
    if str(policy) == SCRIPTED:
        if frame is not None:
            raise ConfigError("--frame applies to .onnx policies only")
        return ScriptedSource()
    path = Path(policy)
    if path.suffix == ".onnx":
        return OnnxSource(path, frame)
    if frame is not None:
        raise ConfigError("--frame applies to .onnx policies only")
    return CheckpointSource(path, device)
