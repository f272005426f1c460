"""The live viewer: one world driven by a policy source, shown in the browser by Newton's viser
viewer (``newton.viewer.ViewerViser``): the hand, the object, the per-collider contact forces as
arrows, and a panel with the trigger slider, target and measured grip (numbers and a live plot), the
object and wrist-motion choice, and the frame rate. Newton's own "Simulation" panel pauses, steps
and resets.

The simulation runs on the calling thread (:meth:`LiveViewer.run`); browser events arrive on
viser's threads and only set values that the next decision reads: a slider move sets the trigger
``u`` the policy sees in the observation of the next decision (the env's ``TriggerSignal`` holds
``u`` through ``fixed_levels``).

The wrist does not get the simulator's random rotation here (``SimConfig.random_wrist_rotation``
off): it starts at the world origin with the OVR axes (thumb up, palm towards -y, fingers along -x),
so the browser's camera, aimed once, looks at the palm. With wrist motion on, the page shows the
scene shifted so that its origin follows the wrist's position with a lag (``CameraConfig.follow_s``)
and a new episode starts every ``motion_episode`` decisions.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

import newton
import numpy as np
import torch
import warp as wp
from torchrl.envs.utils import step_mdp

from forcegrip_rl.assets import load_hand_spec
from forcegrip_rl.recipes.sources import OBJECTS, PolicySource, object_overrides
from forcegrip_rl.sim import HandConfig
from forcegrip_rl.sim.hand import add_hand
from forcegrip_rl.viz.scene import (
    ARROW_COLOR,
    HAND_COLOR,
    OBJECT_COLOR,
    CameraConfig,
    arrow_segments,
    camera_frame,
    follow_gain,
    force_arrows,
)

__all__ = ["LiveViewer", "ViewConfig"]

WRIST_MOTIONS = ("still", "random (P3)")
_UNIT_SCALE = {
    int(newton.GeoType.ELLIPSOID): (1.0, 1.0, 1.0),
    int(newton.GeoType.BOX): (1.0, 1.0, 1.0),
    int(newton.GeoType.CYLINDER): (1.0, 1.0),
}
"""Unit prototypes of the object shapes, rescaled per episode by instance scales."""


@dataclass
class ViewConfig:
    """Settings of the live viewer."""

    host: str = "127.0.0.1"
    """Address the web server binds to ("0.0.0.0": every interface, to view from another machine)."""
    port: int = 8080
    """Port of the web server (0: any free port; see :attr:`LiveViewer.url`)."""
    obj: str = "random"
    """Object at start: "random" (sphere, box or cylinder per episode), one of them, or "can"."""
    wrist_motion: bool = False
    """Random wrist motion (curriculum P3) at start instead of a still wrist."""
    trigger: float = 0.0
    """Trigger u in [0, 1] at start (target grip = f_max * u)."""
    rate: float | None = None
    """Decisions per second of wall time the loop aims at; None: real time (the policy's own decision
    rate, 30 for the default physics); 0: as fast as it can."""
    paused: bool = False
    """Start paused (Newton's "Pause" box in the page resumes)."""
    arrow_scale: float = 0.002
    """Contact-force arrow length per newton [m/N]."""
    plot_seconds: float = 10.0
    """Time span of the live grip plot [s]."""
    motion_episode: int = 90
    """With wrist motion on, a new episode starts every this many decisions (training's 3 s), so the
    wrist's random walk of velocities stays in the range the policy was trained on."""
    panel_every: int = 3
    """Refresh the panel's numbers and plot every this many frames (3: 10 times a second)."""
    seed: int = 0
    """Seed of the env (objects, initial poses)."""
    camera: CameraConfig = field(
        default_factory=lambda: CameraConfig(eye=(0.07, -0.31, 0.2), target=(-0.045, -0.035, 0.005))
    )
    """Initial browser camera, in the (fixed) wrist frame (orbit: drag; zoom: wheel). It looks
    between the fingers and the wrist, so the hand stays clear of the panel on the right."""

    def __post_init__(self):
        if self.obj not in OBJECTS:
            raise ValueError(f"ViewConfig.obj must be one of {OBJECTS}, got {self.obj!r}")
        if not 0.0 <= self.trigger <= 1.0:
            raise ValueError(f"ViewConfig.trigger must be in [0, 1], got {self.trigger}")
        if (
            (self.rate is not None and self.rate < 0.0)
            or self.plot_seconds <= 0.0
            or self.panel_every < 1
            or self.motion_episode < 1
        ):
            raise ValueError(
                "ViewConfig: rate None or >= 0, plot_seconds > 0, panel_every >= 1 and motion_episode >= 1"
            )
        if not 0 <= self.port < 65536:
            raise ValueError(f"ViewConfig.port must be in [0, 65535], got {self.port}")


class LiveViewer:
    """The browser viewer of one world driven by ``source`` (see the module docstring).

    Thread-safe controls (also what the panel calls): :meth:`set_trigger`, :meth:`set_object`,
    :meth:`set_wrist_motion`, :meth:`request_reset`, :meth:`stop` (pausing: Newton's "Pause" box).
    Read-outs: :attr:`observation` (what the policy sees at the next decision), :attr:`decisions`,
    :attr:`history` (per decision: trigger, target [kgf], grip [kgf]), :attr:`decision_rate`.
    """

    def __init__(self, source: PolicySource, cfg: ViewConfig | None = None, device: str | torch.device = "cpu"):
        self.source, self.cfg = source, cfg or ViewConfig()
        self.device = torch.device(device)
        c = self.cfg
        self._lock = threading.Lock()
        self._trigger = float(c.trigger)
        self._wrist_motion = bool(c.wrist_motion)
        self._pending_object: str | None = None
        self._reset_requested = False
        self._stop = threading.Event()
        self.decisions = 0
        """Decisions simulated so far."""
        self.restarts = 0
        """Episodes started by the env itself (the object left the hand)."""
        self.hz = source.decision_hz
        """The policy's decisions per second of simulated time (the env's ``1 / decision_dt``)."""
        self.history: deque[tuple[float, float, float]] = deque(maxlen=max(2, round(c.plot_seconds * self.hz)))
        """Last ``plot_seconds`` of decisions: (trigger u seen, target f_max * u [kgf], measured grip [kgf])."""
        self.decision_rate = 0.0
        """Measured decisions per second of wall time (moving average over about a second)."""
        self._frames = 0

        self.viewer = newton.viewer.ViewerViser(
            host=c.host, port=c.port, paused=c.paused, label="ForceGrip", verbose=False
        )
        try:
            self._display_model()
            self.obj = c.obj
            self._build_env(c.obj)
            self._setup_panel()
            self.viewer.set_reset_callback(self.request_reset)
            self._aim_camera()
            self._draw()
        except BaseException:  # a failed start leaves no web server (nor env) behind
            self.viewer.close()
            if getattr(self, "env", None) is not None:
                self.env.close()
            raise

    # ------------------------------------------------------------------ public controls
    @property
    def url(self) -> str:
        """Address of the page."""
        host = "127.0.0.1" if self.cfg.host in ("0.0.0.0", "") else self.cfg.host
        return f"http://{host}:{self.viewer.server.get_port()}"

    @property
    def trigger(self) -> float:
        """The trigger u that the next decision writes into the observation."""
        return self._trigger

    def set_trigger(self, u: float) -> None:
        """Set the trigger u in [0, 1]; the policy sees it in the observation of the next decision."""
        u = float(u)
        if not 0.0 <= u <= 1.0:
            raise ValueError(f"trigger must be in [0, 1], got {u}")
        self._trigger = u
        if abs(self._slider.value - u) > 1e-9:
            self._slider.value = u

    def set_object(self, obj: str) -> None:
        """Switch to another object (one of ``OBJECTS``): the env is rebuilt at the next decision."""
        if obj not in OBJECTS:
            raise ValueError(f"object must be one of {OBJECTS}, got {obj!r}")
        with self._lock:
            self._pending_object = obj

    def set_wrist_motion(self, enabled: bool) -> None:
        """Random wrist motion (P3) on or off from the next decision."""
        self._wrist_motion = bool(enabled)

    def request_reset(self) -> None:
        """Start a new episode (new object draw) at the next decision."""
        with self._lock:
            self._reset_requested = True

    def stop(self) -> None:
        """Make :meth:`run` return after its current decision."""
        self._stop.set()

    # ------------------------------------------------------------------ setup
    def _display_model(self) -> None:
        """A hand-only Newton model for the viewer (the simulator's model has one object row per
        world whose per-episode size Newton's viewer would not follow; the object is drawn apart)."""
        builder = newton.ModelBuilder(gravity=(0.0, 0.0, -9.81))
        add_hand(builder, load_hand_spec(), HandConfig())
        self._model = builder.finalize(device="cpu")
        self._model.shape_color.assign(np.tile(np.asarray(HAND_COLOR, dtype=np.float32), (self._model.shape_count, 1)))
        self._state = self._model.state()
        self._hand_q = wp.to_torch(self._state.body_q).view(-1, 7)
        self.viewer.set_model(self._model)
        for geo, unit in _UNIT_SCALE.items():
            self.viewer.log_geo(f"/geometry/object_{geo}", geo, unit, 0.0, True)

    def _build_env(self, obj: str) -> None:
        overrides = {"episode_length": 10**9, **object_overrides(obj)}
        overrides["sim"] = {**overrides.get("sim", {}), "random_wrist_rotation": False}
        env = self.source.make_env(overrides, 1, self.device, self.cfg.seed)
        if "mesh" in env.base_env.sim.cfg.object.types:
            env.close()
            raise ValueError("the live viewer draws primitive objects only; this env draws mesh objects")
        self.env, self.sim = env, env.base_env.sim
        self._signal, self._wrist, self.f_max = self.env.trigger, self.env.wrist, self.env.config.f_max
        self._signal.fixed_levels = torch.full((1,), self._trigger, device=self.env.device)
        self._wrist.enabled = self._wrist_motion
        self.observation = self.env.reset()
        """The tensordict the policy acts on at the next decision (its "trigger" is what it sees)."""
        self.source.reset(torch.ones(1, dtype=torch.bool, device=self.env.device))
        self._follow(reset=True)
        self.obj = obj

    def _setup_panel(self) -> None:
        gui = self.viewer.server.gui
        with gui.add_folder("ForceGrip", order=-1.0):
            gui.add_markdown(f"**{self.source.label}**")
            self._slider = gui.add_slider("trigger u", 0.0, 1.0, 0.01, self._trigger, hint="target grip = f_max x u")
            self._readout = gui.add_markdown("")
            x = np.zeros(1)
            self._plot = gui.add_uplot(
                data=(x, x, x),
                series=(
                    {"label": "t [s]"},
                    {"label": "target [kgf]", "stroke": "#222222", "width": 2, "dash": [6, 4]},
                    {"label": "grip [kgf]", "stroke": "#db1f1a", "width": 2},
                ),
                scales={"x": {"time": False}, "y": {"auto": False, "range": [0.0, 1.3 * self.f_max]}},
                aspect=1.6,
            )
            self._object_menu = gui.add_dropdown("object", OBJECTS, initial_value=self.obj)
            self._motion_menu = gui.add_dropdown(
                "wrist motion", WRIST_MOTIONS, initial_value=WRIST_MOTIONS[int(self._wrist_motion)]
            )
            reset = gui.add_button("new episode")

        @self._slider.on_update
        def _(event) -> None:
            self._trigger = float(np.clip(event.target.value, 0.0, 1.0))

        @self._object_menu.on_update
        def _(event) -> None:
            if event.target.value != self.obj:
                self.set_object(event.target.value)

        @self._motion_menu.on_update
        def _(event) -> None:
            self.set_wrist_motion(event.target.value == WRIST_MOTIONS[1])

        @reset.on_click
        def _(_event) -> None:
            self.request_reset()

    def _aim_camera(self) -> None:
        """Aim every client's camera (and that of clients still to come) at the palm."""
        s = self.sim
        eye, rot = camera_frame(self.cfg.camera, s.wrist_pos_w[0], s.wrist_quat_w[0])
        target = eye - rot[:, 2] * np.linalg.norm(np.subtract(self.cfg.camera.eye, self.cfg.camera.target))
        # ViewerViser.set_camera takes pitch/yaw and keeps its old orbit distance (metres away from
        # a hand); its camera request (position, look-at, up) is what it sends to every client.
        self.viewer._set_camera_request(eye, target, rot[:, 1], fov=self.cfg.camera.fov_deg)

    # ------------------------------------------------------------------ loop
    def _apply_requests(self) -> None:
        with self._lock:
            obj, self._pending_object = self._pending_object, None
            reset, self._reset_requested = self._reset_requested, False
        if obj is not None and obj != self.obj:
            self.viewer.show_loading_splash(f"building the {obj} world ...")
            self.env.close()
            self._build_env(obj)
            self.viewer.hide_loading_splash()
            self.history.clear()
        elif reset:
            self._new_episode()
        if self._object_menu.value != self.obj:
            self._object_menu.value = self.obj

    def _new_episode(self) -> None:
        self._signal.fixed_levels = torch.full((1,), self._trigger, device=self.env.device)
        self.observation = self.env.reset()
        self.source.reset(torch.ones(1, dtype=torch.bool, device=self.env.device))
        self._follow(reset=True)

    def _follow(self, reset: bool = False) -> None:
        """Move the displayed frame's origin towards the wrist (``camera.follow_s``), or onto it."""
        wrist = self.sim.wrist_pos_w[0].detach().double().cpu()
        gain = 1.0 if reset else follow_gain(self.cfg.camera, 1.0 / self.hz)
        self.origin = wrist.clone() if reset else self.origin + gain * (wrist - self.origin)
        """The world point shown at the page's origin [m] (float64, CPU): the wrist's position at the
        episode's start, then following it with ``camera.follow_s``."""

    @torch.no_grad()
    def step(self) -> None:
        """One decision: pending panel requests, the policy on :attr:`observation`, the env step
        (with the current trigger written into the next observation), automatic restarts."""
        self._apply_requests()
        self._wrist.enabled = self._wrist_motion
        seen = float(self.observation["trigger"].reshape(-1)[0])
        self._signal.fixed_levels = torch.full((1,), self._trigger, device=self.env.device)
        out = self.env.step(self.source(self.observation))
        self.observation = step_mdp(out, exclude_action=False)
        done = out["next", "done"].reshape(1)
        if bool(done[0]):  # one world on the host: reset only when it ended (the env's every-decision
            self.observation = self.env.maybe_reset(self.observation)  # reset path is for GPUs)
            self.source.reset(done)
            self.restarts += 1
            self._follow(reset=True)
        elif self._wrist_motion and int(self.observation["step_count"].reshape(-1)[0]) >= self.cfg.motion_episode:
            self._new_episode()
        else:
            self._follow()
        self.decisions += 1
        grip = float(out["next", "grip_kgf"].reshape(-1)[0])
        self.history.append((seen, self.f_max * seen, grip))

    def _draw(self) -> None:
        v, s = self.viewer, self.sim
        v.begin_frame(self.decisions / self.hz)
        origin = self.origin.float()  # shown at the world origin (it follows the wrist's position)
        self._hand_q.copy_(wp.to_torch(s.body_q_array)[0, : self._hand_q.shape[0]])
        self._hand_q[:, :3] -= origin
        v.log_state(self._state)
        geo, scale = self._object()
        for g in _UNIT_SCALE:
            name = f"/object/{g}"
            if g != geo:
                v.log_instances(name, f"/geometry/object_{g}", None, None, None, None, hidden=True)
                continue
            pose = torch.cat([s.object_pos_w[0].cpu() - origin, s.object_quat_w[0].cpu()])
            pose = wp.array(pose.numpy()[None], dtype=wp.transform)
            v.log_instances(
                name,
                f"/geometry/object_{g}",
                pose,
                wp.array([scale], dtype=wp.vec3),
                wp.array([OBJECT_COLOR], dtype=wp.vec3),
                None,
            )
        starts, tips, mag = force_arrows(s, 0, self.cfg.arrow_scale)
        starts, tips = starts - origin.numpy(), tips - origin.numpy()
        keep = mag >= 0.05
        if keep.any():  # viser draws lines only: the heads are strokes too
            a, b = arrow_segments(starts[keep], tips[keep])
            v.log_lines("/contact_forces", wp.array(a, dtype=wp.vec3), wp.array(b, dtype=wp.vec3), ARROW_COLOR, 0.04)
        else:
            v.log_lines("/contact_forces", None, None, ARROW_COLOR)
        self._frames += 1
        if self._frames % self.cfg.panel_every == 1 or self.cfg.panel_every == 1:
            self._update_panel()
        v.end_frame()

    def _object(self) -> tuple[int, tuple[float, float, float]]:
        """The object's prototype id and its instance scale (semi-axes, half extents, or r, r, half height)."""
        t = int(self.sim.object_type[0])
        size = tuple(float(x) for x in self.sim.object_size[0])
        return int((newton.GeoType.ELLIPSOID, newton.GeoType.BOX, newton.GeoType.CYLINDER)[t]), size

    def _update_panel(self) -> None:
        u = self._trigger
        grip = self.history[-1][2] if self.history else float(self.sim.grip_kgf[0])
        self._readout.content = (
            f"target **{self.f_max * u:.1f} kgf** &nbsp; grip **{grip:.1f} kgf**  \n"
            f"{self.decision_rate:.1f} decisions/s (real time: {self.hz:g}) &nbsp; restarts {self.restarts}"
        )
        if len(self.history) >= 2:
            h = np.asarray(self.history, dtype=np.float64)
            t = (self.decisions - len(h) + np.arange(len(h))) / self.hz
            self._plot.data = (t, h[:, 1], h[:, 2])

    def run(self, decisions: int | None = None) -> None:
        """Simulate and draw until :meth:`stop` (or ``decisions`` decisions, or the viewer closes),
        at ``cfg.rate`` decisions per second of wall time (default: real time) when the machine keeps up."""
        rate = self.hz if self.cfg.rate is None else self.cfg.rate
        period = 1.0 / rate if rate > 0 else 0.0
        start, last = self.decisions, None
        deadline = time.perf_counter()
        while not self._stop.is_set() and self.viewer.is_running():
            if decisions is not None and self.decisions - start >= decisions:
                break
            t0 = time.perf_counter()
            if self.viewer.should_step():
                if last is not None:  # moving average over about a second of decisions
                    rate = 1.0 / max(t0 - last, 1e-6)
                    self.decision_rate = rate if not self.decision_rate else 0.97 * self.decision_rate + 0.03 * rate
                last = t0
                self.step()
            else:  # paused: a new object or episode asked for in the page still takes effect
                last = None
                self._apply_requests()
                if not period:  # flat out but paused: redraw at real time, not in a busy loop
                    time.sleep(1.0 / self.hz)
            self._draw()
            if period:  # a decision every period on average; a late one is not caught up on
                deadline = max(deadline + period, time.perf_counter() - period)
                time.sleep(max(0.0, deadline - time.perf_counter()))

    def close(self) -> None:
        """Stop the web server and free the env."""
        self.viewer.close()
        self.env.close()
