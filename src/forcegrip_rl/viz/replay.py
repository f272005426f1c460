"""Headless replays: one world of a :class:`~forcegrip_rl.sim.HandSimulator` rendered decision by
decision with Newton's ray-traced camera (``newton.sensors.SensorCamera``, Warp kernels: runs on
the CPU as on CUDA, no display or OpenGL needed), the per-collider contact-force arrows drawn over
it, and a strip below with the trigger's target 10 kgf x u and the measured grip so far. Frames go
to an MP4 (imageio-ffmpeg) or GIF (Pillow) file and to PNG key frames.

    rec = ReplayRecorder(env.base_env.sim, decisions=300, f_max=10.0, video=Path("play.gif"), keyframes=4)
    for t in range(300):
        ...  # one decision
        rec.capture(trigger=u, grip_kgf=grip, new_episode=done)
    files = rec.close()
"""

from __future__ import annotations

import glob
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp
from PIL import Image, ImageDraw, ImageFont

from forcegrip_rl.envs import DECISION_HZ
from forcegrip_rl.viz.scene import ARROW_COLOR, CameraConfig, camera_frame, color_shapes, follow_gain, force_arrows

__all__ = ["VIDEO_FORMATS", "ReplayConfig", "ReplayRecorder", "ReplayRenderer", "TraceStrip"]

VIDEO_FORMATS = ("gif", "mp4")


@dataclass
class ReplayConfig:
    """Look of a rendered replay."""

    width: int = 480
    """Frame width [px] (a multiple of 16, the video codecs' block size)."""
    height: int = 320
    """Height of the 3D view [px]."""
    trace_height: int = 112
    """Height of the trigger/grip strip below the 3D view [px] (0: none). ``height + trace_height``
    must be a multiple of 16."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Camera, fixed in the frame of the wrist at the start of each episode (its position following
    the wrist's with a lag)."""
    arrow_scale: float = 0.002
    """Length of a contact-force arrow per newton [m/N] (1 kgf: about 2 cm)."""
    min_arrow_force: float = 0.05
    """Forces below this are not drawn [N]."""
    hidden_depth: float = 0.004
    """A piece of an arrow that lies this much [m] behind the surface the camera sees at its pixel
    (e.g. the arrow of a palm collider behind the object) is drawn thin and pale, as hidden."""
    shadows: bool = True
    """Shadows of a light fixed to the camera (up and to the left of it)."""
    background: tuple[int, int, int] = (236, 238, 242)
    """Background colour (8-bit sRGB)."""
    gif_every: int = 3
    """A GIF keeps every this many decisions (3: 10 frames/s, real time: GIF delays are whole
    hundredths of a second, so 30 frames/s cannot be stored exactly); MP4 keeps all (30 frames/s)."""

    def __post_init__(self):
        if self.width < 64 or self.height < 64 or self.trace_height < 0:
            raise ValueError("ReplayConfig: width and height must be >= 64 px, trace_height >= 0")
        if self.width % 16 or (self.height + self.trace_height) % 16:
            raise ValueError(
                f"ReplayConfig: width ({self.width}) and height + trace_height ({self.height + self.trace_height}) "
                "must be multiples of 16"
            )
        if self.arrow_scale < 0.0 or self.min_arrow_force < 0.0 or self.hidden_depth < 0.0 or self.gif_every < 1:
            raise ValueError("ReplayConfig: arrow_scale, min_arrow_force and hidden_depth must be >= 0, gif_every >= 1")


def _font(size: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


class ReplayRenderer:
    """Renders world ``world`` of ``sim`` as seen by ``cfg.camera`` from the reference wrist pose
    (set by :meth:`anchor`, first at construction): hand, object and contact-force arrows.

    It gives the simulator model's shapes their display colours (``Model.shape_color``, which the
    physics never reads)."""

    def __init__(self, sim, cfg: ReplayConfig | None = None, world: int = 0):
        from newton.sensors import SensorCamera

        self.sim, self.cfg = sim, cfg or ReplayConfig()
        if not 0 <= world < sim.num_worlds:
            raise ValueError(f"world must be in [0, {sim.num_worlds}), got {world}")
        self.world = world
        c = self.cfg
        color_shapes(sim.model, sim.shapes_per_world, sim.object_shape_row)
        r, g, b = c.background
        self._camera = SensorCamera(
            sim.model,
            default_clear_data=SensorCamera.ClearData(clear_color=0xFF000000 | (b << 16) | (g << 8) | r),
            default_render_config=SensorCamera.RenderConfig(enable_shadows=c.shadows),
            load_textures=False,
        )
        self._camera.set_ambient_light((0.35, 0.35, 0.37), (0.18, 0.18, 0.2))
        dev = sim.model.device
        self._fov = math.radians(c.camera.fov_deg)
        self._rays = SensorCamera.compute_camera_rays_pinhole(c.width, c.height, camera_fov=self._fov, device=dev)
        self._color = self._camera.allocate_image_color(1, c.width, c.height)
        self._depth = self._camera.allocate_image_depth_forward(1, c.width, c.height)
        self._shape = self._camera.allocate_image_shape_index(1, c.width, c.height)
        self._collider_shapes = world * sim.shapes_per_world + np.asarray(sim.capsule_shape_rows)
        self._world_index = wp.array([world], dtype=wp.int32, device=dev)
        self.anchor()

    def anchor(self) -> None:
        """Fix the camera to the world's current wrist pose (call at each new episode)."""
        s, w = self.sim, self.world
        self._ref_pos = s.wrist_pos_w[w].detach().double().cpu().clone()
        self._ref_quat = s.wrist_quat_w[w].detach().double().cpu().clone()
        self._place()
        light = self._rot @ np.array([0.45, -0.6, -1.0])  # from up-left behind the camera
        light /= np.linalg.norm(light)
        self._camera.create_default_light(enable_shadows=self.cfg.shadows, direction=wp.vec3f(*light.tolist()))

    def follow(self, dt: float | None = None) -> None:
        """Move the viewpoint towards the wrist's current position as ``cfg.camera.follow_s`` says
        for ``dt`` [s] (default: one decision of the simulator; call once per decision)."""
        gain = follow_gain(self.cfg.camera, self.sim.cfg.decision_dt if dt is None else dt)
        if gain:
            self._ref_pos += gain * (self.sim.wrist_pos_w[self.world].detach().double().cpu() - self._ref_pos)
            self._place()

    def _place(self) -> None:
        self._eye, self._rot = camera_frame(self.cfg.camera, self._ref_pos, self._ref_quat)
        q = wp.quat_from_matrix(wp.mat33(*self._rot.astype(np.float32).flatten().tolist()))
        self._transform = wp.array(
            [wp.transform(wp.vec3(*self._eye.tolist()), q)], dtype=wp.transformf, device=self.sim.model.device
        )

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (K, 2) (x right, y down) of world points (K, 3) [m], and whether each
        is in front of the camera (K,)."""
        local = (points - self._eye) @ self._rot  # camera frame: x right, y up, looking along -z
        depth = -local[:, 2]
        focal = 0.5 * self.cfg.height / math.tan(0.5 * self._fov)
        z = np.maximum(depth, 1e-6)
        px = 0.5 * self.cfg.width + focal * local[:, 0] / z
        py = 0.5 * self.cfg.height - focal * local[:, 1] / z
        return np.stack([px, py], axis=1), depth > 1e-3

    def render(self) -> np.ndarray:
        """The world's current state: (height, width, 3) uint8 RGB."""
        s, c = self.sim, self.cfg
        s.model.bvh_refit_shapes(s.state_0)
        self._camera.update(
            s.state_0,
            self._transform,
            self._rays,
            color_image=self._color,
            forward_depth_image=self._depth,
            shape_index_image=self._shape,
            world_indices=self._world_index,
        )
        rgba = self._color.numpy()[0].view(np.uint8).reshape(c.height, c.width, 4)
        image = Image.fromarray(rgba[..., :3].copy())
        self._draw_arrows(ImageDraw.Draw(image))
        return np.asarray(image)

    def _draw_arrows(self, draw: ImageDraw.ImageDraw, pieces: int = 12) -> None:
        """The contact-force arrows over the last render, each shaft in ``pieces`` pieces depth-tested
        against it (a piece behind a surface of another shape than its own collider, which the arrow
        crosses from the contact out, is thin and pale; the head as the piece at the tip)."""
        starts, tips, mag = force_arrows(self.sim, self.world, self.cfg.arrow_scale)
        keep = mag >= max(self.cfg.min_arrow_force, 1e-6)
        if not keep.any():
            return
        starts, tips, own = starts[keep], tips[keep], self._collider_shapes[keep]
        f = np.linspace(0.0, 1.0, pieces + 1)
        points = starts[:, None] + f[None, :, None] * (tips - starts)[:, None]  # (K, pieces + 1, 3)
        flat, ok = self.project(points.reshape(-1, 3))
        pixels, ok = flat.reshape(len(starts), pieces + 1, 2), ok.reshape(len(starts), pieces + 1).all(1)
        middles = 0.5 * (points[:, 1:] + points[:, :-1]).reshape(-1, 3)
        hidden = self._behind_surface(middles, self.project(middles)[0], np.repeat(own, pieces))
        hidden = hidden.reshape(len(starts), pieces)
        shown = tuple(int(255 * v) for v in ARROW_COLOR)
        pale = tuple(int(255 * (0.35 * v + 0.65)) for v in ARROW_COLOR)
        for px, visible, behind in zip(pixels, ok, hidden):
            if not visible:
                continue
            for i in range(pieces):
                draw.line(
                    [tuple(px[i]), tuple(px[i + 1])], fill=pale if behind[i] else shown, width=2 if behind[i] else 3
                )
            a, b = px[0], px[-1]
            d = b - a
            length = float(np.hypot(*d))
            if length < 1.0:
                continue
            u = d / length
            head = min(9.0, 0.5 * length + 3.0)
            n = np.array([-u[1], u[0]])
            base = b - head * u
            color = pale if behind[-1] else shown
            draw.polygon([tuple(b), tuple(base + 0.5 * head * n), tuple(base - 0.5 * head * n)], fill=color)

    def _behind_surface(self, points: np.ndarray, pixels: np.ndarray, own: np.ndarray) -> np.ndarray:
        """(K,) whether world points (K, 3) [m] lie more than ``cfg.hidden_depth`` behind the surface
        the last render saw at their pixels (K, 2) (planar depth), that surface not being of the
        points' own shapes ``own`` (K,) (no surface there: not hidden)."""
        h, w = self.cfg.height, self.cfg.width
        x = np.clip(pixels[:, 0].astype(int), 0, w - 1)
        y = np.clip(pixels[:, 1].astype(int), 0, h - 1)
        seen = self._depth.numpy()[0][y, x]
        other = self._shape.numpy()[0][y, x].astype(np.int64) != own
        depth = -((points - self._eye) @ self._rot)[:, 2]
        return other & (seen > 0.0) & np.isfinite(seen) & (depth > seen + self.cfg.hidden_depth)


class TraceStrip:
    """The strip under a frame: target ``f_max * u`` (dashed, dark) and measured grip (red) [kgf]
    against time over the whole replay, drawn up to the current decision, restarts marked (pink),
    and the current values above."""

    def __init__(self, width: int, height: int, decisions: int, f_max: float, decision_hz: float = DECISION_HZ):
        self.width, self.height, self.decisions, self.f_max = width, height, max(decisions, 2), f_max
        self.hz = decision_hz
        self._font = _font(13)
        self._small = _font(11)
        self._left, self._top, self._bottom = 40, 24, 16

    def _xy(self, t: np.ndarray, kgf: np.ndarray) -> list[tuple[float, float]]:
        w = self.width - self._left - 8
        h = self.height - self._top - self._bottom
        y_max = 1.25 * self.f_max
        x = self._left + w * t / (self.decisions - 1)
        y = self._top + h * (1.0 - np.clip(kgf, 0.0, y_max) / y_max)
        return list(zip(x.tolist(), y.tolist()))

    def draw(self, trigger: list[float], grip: list[float], restarts: list[int]) -> np.ndarray:
        """(height, width, 3) uint8: the traces of decisions 0..len(trigger)-1."""
        image = Image.new("RGB", (self.width, self.height), (255, 255, 255))
        d = ImageDraw.Draw(image)
        grid = (215, 218, 224)
        for kgf in (0.0, 0.5 * self.f_max, self.f_max):
            (x0, y), (x1, _) = self._xy(np.array([0.0, self.decisions - 1.0]), np.array([kgf, kgf]))
            d.line([(x0, y), (x1, y)], fill=grid, width=1)
            d.text((self._left - 4, y), f"{kgf:g}", fill=(90, 90, 90), font=self._small, anchor="rm")
        seconds = (self.decisions - 0.5) / self.hz  # a whole second within half a decision of the end is labelled
        for s in range(int(seconds) + 1):
            (x, y), _ = self._xy(np.array([min(s * self.hz, self.decisions - 1.0), 0.0]), np.zeros(2))
            d.text((x, y + 2), f"{s}s", fill=(90, 90, 90), font=self._small, anchor="mt")
        t = np.arange(len(trigger), dtype=np.float64)
        for r in restarts:
            (x, y0), (_, y1) = self._xy(np.array([r, r], dtype=np.float64), np.array([0.0, 1.25 * self.f_max]))
            d.line([(x, y0), (x, y1)], fill=(240, 150, 150), width=1)
        target = self.f_max * np.asarray(trigger, dtype=np.float64)
        if len(t) >= 2:
            pts = self._xy(t, target)
            for k in range(0, len(pts) - 1, 2):  # dashed
                d.line([pts[k], pts[k + 1]], fill=(40, 40, 40), width=2)
            d.line(
                self._xy(t, np.asarray(grip, dtype=np.float64)), fill=tuple(int(255 * v) for v in ARROW_COLOR), width=2
            )
        if len(t):
            (x, y0), (_, y1) = self._xy(np.array([t[-1], t[-1]]), np.array([0.0, 1.25 * self.f_max]))
            d.line([(x, y0), (x, y1)], fill=(150, 150, 150), width=1)
            x = self._left
            for text, color in (
                (f"t {t[-1] / self.hz:4.2f} s", (90, 90, 90)),
                (f"u {trigger[-1]:.2f}", (90, 90, 90)),
                (f"target {target[-1]:4.1f} kgf", (40, 40, 40)),
                (f"grip {grip[-1]:4.1f} kgf", tuple(int(255 * v) for v in ARROW_COLOR)),
            ):
                d.text((x, 4), text, fill=color, font=self._font)
                x += d.textlength(text, font=self._font) + 14
        return np.asarray(image)


class _VideoWriter:
    """Frames to an MP4 (imageio-ffmpeg, H.264, ``fps`` frames/s) or GIF (Pillow, every ``every``-th
    frame, in real time)."""

    def __init__(self, path: Path, every: int, fps: float):
        self.path, self.format = path, path.suffix.lower().lstrip(".")
        if self.format not in VIDEO_FORMATS:
            raise ValueError(f"video file must end in one of {['.' + f for f in VIDEO_FORMATS]}, got {path.name}")
        path.parent.mkdir(parents=True, exist_ok=True)
        self._every, self._count, self._frames, self._writer, self._fps = every, 0, [], None, fps
        if self.format == "mp4":
            try:
                import imageio.v2 as imageio
                import imageio_ffmpeg  # noqa: F401 (the ffmpeg binary imageio writes MP4 with)
            except ImportError as err:
                raise ImportError(f"MP4 videos need imageio-ffmpeg: pip install 'forcegrip-rl[view]' ({err})") from err
            self._writer = imageio.get_writer(
                path, fps=fps, codec="libx264", quality=6, pixelformat="yuv420p", ffmpeg_log_level="error"
            )

    def append(self, frame: np.ndarray) -> None:
        if self._writer is not None:
            self._writer.append_data(frame)
        elif self._count % self._every == 0:
            self._frames.append(Image.fromarray(frame).quantize(128, method=Image.Quantize.FASTOCTREE, dither=0))
        self._count += 1

    def close(self) -> bool:
        """Finish the file; whether it was written (a GIF of no frame is not)."""
        if self._writer is not None:
            self._writer.close()
        elif self._frames:
            duration = round(1000.0 * self._every / self._fps)
            self._frames[0].save(self.path, save_all=True, append_images=self._frames[1:], duration=duration, loop=0)
        return self._writer is not None or bool(self._frames)


class ReplayRecorder:
    """Renders one world at every :meth:`capture` (after a decision) into a video and key frames.

    Args:
        sim: the simulator.
        decisions: length of the replay [decisions]: the strip's time axis and the key frames'
            spacing (a replay may stop earlier).
        f_max: grip force at full trigger [kgf].
        video: ``.mp4`` or ``.gif`` file to write, or None.
        keyframes: PNG frames to write at evenly spaced decisions (first and last included).
        keyframe_stem: the PNGs are ``<stem>_frameNNNN.png`` (NNNN: the decision); needed if keyframes > 0.
            Such files of an earlier replay are removed at construction (a replay's frames replace its own).
        The video's frame rate and the strip's time axis are the simulator's decisions
        (``sim.cfg.decision_dt``).
        cfg: the look; world: the world shown.
    """

    def __init__(
        self,
        sim,
        decisions: int,
        f_max: float,
        *,
        video: Path | None = None,
        keyframes: int = 0,
        keyframe_stem: Path | None = None,
        cfg: ReplayConfig | None = None,
        world: int = 0,
    ):
        if keyframes < 0 or (keyframes and keyframe_stem is None):
            raise ValueError("keyframes must be >= 0, and keyframe_stem is needed for key frames")
        self.cfg = cfg or ReplayConfig()
        self.world = world
        """The world shown."""
        self.renderer = ReplayRenderer(sim, self.cfg, world)
        hz = 1.0 / sim.cfg.decision_dt
        self.strip = (
            TraceStrip(self.cfg.width, self.cfg.trace_height, decisions, f_max, hz) if self.cfg.trace_height else None
        )
        self._video = _VideoWriter(Path(video), self.cfg.gif_every, hz) if video is not None else None
        count = min(keyframes, decisions)
        self._keys = set(np.linspace(0, decisions - 1, count).round().astype(int).tolist()) if count else set()
        self._stem = keyframe_stem
        if keyframe_stem is not None:  # an earlier replay's key frames of this stem are replaced, not mixed in
            for old in Path(keyframe_stem).parent.glob(
                f"{glob.escape(Path(keyframe_stem).name)}_frame[0-9][0-9][0-9][0-9].png"
            ):
                old.unlink(missing_ok=True)
        self.trigger: list[float] = []
        self.grip: list[float] = []
        self.restarts: list[int] = []
        self.files: list[Path] = []

    def capture(self, trigger: float, grip_kgf: float, new_episode: bool = False) -> np.ndarray:
        """Render the current state with the trace so far (``trigger`` u and ``grip_kgf`` of this
        decision); ``new_episode``: the world started a new episode since the last capture (the
        camera moves to the new wrist pose). Returns the frame (H, W, 3) uint8."""
        t = len(self.trigger)
        if new_episode:
            self.renderer.anchor()
            if t:
                self.restarts.append(t)
        else:
            self.renderer.follow()
        self.trigger.append(float(trigger))
        self.grip.append(float(grip_kgf))
        frame = self.renderer.render()
        if self.strip is not None:
            frame = np.concatenate([frame, self.strip.draw(self.trigger, self.grip, self.restarts)], axis=0)
        if self._video is not None:
            self._video.append(frame)
        if t in self._keys:
            path = Path(f"{self._stem}_frame{t:04d}.png")
            path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(frame).save(path)
            self.files.append(path)
        return frame

    def close(self) -> list[Path]:
        """Finish the video; the files written (key frames, then the video)."""
        if self._video is not None:
            if self._video.close():
                self.files.append(self._video.path)
            self._video = None
        return self.files
