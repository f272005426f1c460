"""Seeing the hand: rendered replays (Newton's ray-traced camera on the CPU) and the live browser
viewer, driven through the page in Debian's headless Chromium."""

import csv
import shutil
import threading
import time
from io import BytesIO
from types import SimpleNamespace

import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from PIL import Image
from test_ppo_recipe import smoke_config

from forcegrip_rl.assets import load_hand_json, load_hand_spec
from forcegrip_rl.envs import EnvConfig
from forcegrip_rl.envs.config import CAN_SIZE
from forcegrip_rl.recipes.evaluate import main as evaluate_main
from forcegrip_rl.recipes.export import main as export_main
from forcegrip_rl.recipes.play import _write as play_write
from forcegrip_rl.recipes.play import main as play_main
from forcegrip_rl.recipes.play import play, profile_name, trigger_profile
from forcegrip_rl.recipes.ppo import train
from forcegrip_rl.recipes.sources import ScriptedSource, load_source
from forcegrip_rl.recipes.trained import env_config
from forcegrip_rl.sim import HandSimulator, SimConfig
from forcegrip_rl.sim.rotations import quat_apply, quat_apply_inv
from forcegrip_rl.viz.replay import ReplayConfig, ReplayRecorder
from forcegrip_rl.viz.scene import force_arrows

FLEXION = torch.tensor([bool(d["is_flexion"]) for j in load_hand_json()["joints"] for d in j["dofs"]])
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    return train(smoke_config(tmp_path_factory.mktemp("smoke")))["run_dir"]


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels whose colour differs by more than 30 (of 255) in some channel."""
    return float((np.abs(a.astype(int) - b.astype(int)).max(-1) > 30).mean())


def _not_background(img: np.ndarray) -> float:
    """Fraction of pixels that differ from the image's most common colour (the background)."""
    flat = img.reshape(-1, img.shape[-1]).astype(int)
    colors, counts = np.unique(flat, axis=0, return_counts=True)
    return float((np.abs(flat - colors[counts.argmax()]).max(-1) > 30).mean())


# ----------------------------------------------------------------------------------- replays
def test_force_arrows_end_at_the_contact_and_point_at_the_object():
    spec = load_hand_spec()
    n = len(spec.capsule_names)
    force = torch.zeros(1, n, 3)
    force[0, 7] = torch.tensor([0.0, 3.0, 4.0])  # 5 N on collider 7, wrist frame (the force on the collider)
    h = np.sqrt(0.5)  # cos and sin of 45 deg
    wrist_q = torch.tensor([[0.0, 0.0, h, h]])  # xyzw: 90 deg about world z
    body_q = torch.tensor([h, 0.0, 0.0, h]).expand(1, spec.num_bodies, 4)  # every body 90 deg about world x
    body_p = torch.tensor([0.1, 0.2, 0.3]).expand(1, spec.num_bodies, 3)
    sim = SimpleNamespace(
        spec=spec,
        body_pos_w=body_p,
        body_quat_w=body_q,
        wrist_quat_w=wrist_q,
        object_pos_w=torch.tensor([[0.05, 0.25, 0.35]]),
        contact_force=force,
    )
    starts, tips, mag = force_arrows(sim, 0, scale=0.01)
    np.testing.assert_allclose(mag, [5.0 if c == 7 else 0.0 for c in range(n)], atol=1e-6)
    force_w = np.array([-3.0, 0.0, 4.0])  # the wrist-frame force turned 90 deg about z
    np.testing.assert_allclose(starts[7] - tips[7], 0.01 * force_w, atol=1e-9)  # 1 cm per N, along the force
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    a, b = (np.array([0.1, 0.2, 0.3]) + rot_x @ np.asarray(v) for v in (spec.capsule_start[7], spec.capsule_end[7]))
    centre = sim.object_pos_w[0].numpy()
    axis = a + np.clip(np.dot(centre - a, b - a) / np.dot(b - a, b - a), 0, 1) * (b - a)
    # the tip is on the collider's surface, on the side the force pushes it away from
    np.testing.assert_allclose(tips[7], axis - spec.capsule_radius[7] * force_w / 5.0, atol=1e-7)
    np.testing.assert_allclose(starts[0], tips[0])  # no force: no arrow


def test_replay_frames_change_when_the_fingers_move(tmp_path):
    sim = HandSimulator(SimConfig(num_worlds=1, device="cpu", seed=3))
    cfg = ReplayConfig(width=320, height=224, trace_height=96)
    rec = ReplayRecorder(sim, 24, 10.0, video=tmp_path / "r.mp4", keyframes=2, keyframe_stem=tmp_path / "r", cfg=cfg)
    action = torch.zeros(1, 23)
    frames = []
    for t in range(24):
        action[0, FLEXION] = -1.0 if t >= 4 else 0.0  # close the hand after 4 decisions
        sim.step(action)
        frames.append(rec.capture(t / 23.0, float(sim.grip_kgf[0]), new_episode=False))
    view = [f[: cfg.height] for f in frames]
    assert frames[0].shape == (320, 320, 3)
    assert _not_background(view[0]) > 0.15  # the hand and the object fill part of the view
    assert _changed(view[2], view[3]) < 0.01  # still fingers: (almost) the same picture
    assert _changed(view[3], view[-1]) > 0.05  # closed fingers: another picture
    assert _changed(frames[3][cfg.height :], frames[-1][cfg.height :]) > 0.005  # the trace grew

    # the contact-force arrows are drawn where the sensor reports a force (red, or pale red where hidden)
    def red(img):
        r, g, b = img.astype(int).transpose(2, 0, 1)
        return int(((r > 180) & (r - g > 55) & (r - b > 55)).sum())

    before = rec.renderer.render()
    sim.contact_force[0, 10] = torch.tensor([0.0, 20.0, 0.0])
    assert red(rec.renderer.render()) > red(before) + 20
    files = rec.close()
    assert [f.name for f in files] == ["r_frame0000.png", "r_frame0023.png", "r.mp4"]
    video = imageio.mimread(tmp_path / "r.mp4")
    assert len(video) == 24 and video[0].shape == (320, 320, 3)
    np.testing.assert_array_equal(np.asarray(Image.open(files[1]).convert("RGB")), frames[-1])


def test_replay_arrows_are_drawn_where_the_camera_sees_the_scene():
    sim = HandSimulator(SimConfig(num_worlds=1, device="cpu", seed=3))
    sim.step(torch.zeros(1, 23))
    renderer = ReplayRecorder(sim, 2, 10.0, cfg=ReplayConfig(width=320, height=224, trace_height=0)).renderer
    frame = renderer.render()
    pixels, ok = renderer.project(sim.object_pos_w[0].double().numpy()[None])
    r, _, b = frame[int(pixels[0, 1]), int(pixels[0, 0])].astype(int)
    assert ok.all() and b > r + 40  # the object's centre projects onto the ray-traced (blue) object
    spec, bodies = sim.spec, torch.as_tensor(sim.spec.capsule_body, dtype=torch.long)
    centres = torch.as_tensor(0.5 * (np.asarray(spec.capsule_start) + np.asarray(spec.capsule_end)))
    centres = sim.body_pos_w[0, bodies].double() + quat_apply(sim.body_quat_w[0, bodies].double(), centres)
    pixels, _ = renderer.project(centres.numpy())
    seen = [(int(y), int(x)) for x, y in pixels if 0 <= x < frame.shape[1] and 0 <= y < frame.shape[0]]
    background = np.asarray(renderer.cfg.background)
    assert len(seen) >= 15 and all(np.abs(frame[p] - background).max() > 30 for p in seen)  # on the hand or object
    sim.contact_force[0, 10] = torch.tensor([0.0, -20.0, 0.0])  # pushed towards the palm side, the camera's
    starts, tips, _ = force_arrows(sim, 0, renderer.cfg.arrow_scale)
    pixels, _ = renderer.project(0.5 * (starts[10] + tips[10])[None])
    r, g, b = renderer.render()[int(pixels[0, 1]), int(pixels[0, 0])].astype(int)
    assert r > 180 and g < 90 and b < 90  # the middle of collider 10's arrow is red


def test_replay_arrows_behind_the_object_are_drawn_pale():
    sim = HandSimulator(SimConfig(num_worlds=1, device="cpu", seed=3))
    sim.step(torch.zeros(1, 23))
    renderer = ReplayRecorder(sim, 2, 10.0, cfg=ReplayConfig(width=320, height=224, trace_height=0)).renderer
    plain = renderer.render().astype(int)
    spec, bodies = sim.spec, torch.as_tensor(sim.spec.capsule_body, dtype=torch.long)
    ends = [
        sim.body_pos_w[0, bodies].double()
        + quat_apply(sim.body_quat_w[0, bodies].double(), torch.as_tensor(v).double())
        for v in (spec.capsule_start, spec.capsule_end)
    ]
    centre = sim.object_pos_w[0].double()
    full, pale, inside_own = [], [], []
    for k in range(len(spec.capsule_names)):  # a 5 N push on collider k, away from the object's centre
        a, b = ends[0][k], ends[1][k]
        away = a + ((centre - a) @ (b - a) / ((b - a) @ (b - a))).clamp(0, 1) * (b - a) - centre
        sim.contact_force.zero_()
        sim.contact_force[0, k] = quat_apply_inv(sim.wrist_quat_w[0].double(), 5.0 * away / away.norm()).float()
        starts, tips, _ = force_arrows(sim, 0, renderer.cfg.arrow_scale)
        pixels, _ = renderer.project(np.stack([tips[k], 0.5 * (starts[k] + tips[k])]))
        (tx, ty), (mx, my) = pixels.astype(int)
        r, g, bl = renderer.render()[my, mx].astype(int)
        if r > 180 and g < 90:
            full.append(k)
        elif r > 220 and g > 140:
            pale.append(k)
        if plain[ty, tx, 2] > plain[ty, tx, 0] + 40:  # its contact lies behind the (blue) object: pale
            assert k in pale, (k, spec.capsule_names[k], (r, g, bl))
        mid = 0.5 * (starts[k] + tips[k])
        behind = -((mid - renderer._eye) @ renderer._rot)[2] > renderer._depth.numpy()[0][my, mx] + 0.004
        if behind and renderer._shape.numpy()[0][my, mx] == sim.capsule_shape_rows[k]:
            inside_own.append((k, mid, pixels[1]))  # behind its own collider only
    assert len(full) >= 2 and len(pale) >= 6 and inside_own, (full, pale, inside_own)
    k, mid, pixel = inside_own[0]  # an arrow leaves its own collider: hidden by any other shape, not by that
    own = np.array([sim.capsule_shape_rows[k]])
    assert not renderer._behind_surface(mid[None], pixel[None], own)[0]
    assert renderer._behind_surface(mid[None], pixel[None], own + 1)[0]


def test_replay_config_rejects_sizes_codecs_cannot_take():
    with pytest.raises(ValueError, match="multiples of 16"):
        ReplayConfig(width=330)
    with pytest.raises(ValueError, match="multiples of 16"):
        ReplayConfig(height=300, trace_height=10)


def test_play_renders_a_gif_and_key_frames(tmp_path, capsys):
    out = tmp_path / "play"
    args = ["--policy", "scripted", "--seconds", "1", "--worlds", "1", "--device", "cpu", "--out", str(out)]
    assert play_main([*args, "--video", "gif", "--keyframes", "3"]) == 0
    printed = capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert "play_ramp.gif" in names and "play_ramp_frame0029.png" in printed
    assert [n for n in names if n.endswith("png") and "frame" in n] == [
        "play_ramp_frame0000.png",
        "play_ramp_frame0014.png",
        "play_ramp_frame0029.png",
    ]
    gif = Image.open(out / "play_ramp.gif")
    assert gif.n_frames == 10 and gif.info["duration"] == 100  # every 3rd decision at 10 frames/s
    with pytest.raises(SystemExit):  # argparse rejects other formats
        play_main([*args, "--video", "webm"])


def test_evaluate_renders_the_first_episode(smoke_run, tmp_path, capsys):
    out = tmp_path / "eval"
    argv = ["--checkpoint", str(smoke_run), "--episodes", "1", "--num-envs", "1", "--device", "cpu"]
    assert evaluate_main([*argv, "--video", "gif", "--keyframes", "1", "--out", str(out)]) == 0
    assert "rendered:" in capsys.readouterr().out
    gif = Image.open(out / "table2_epoch_000002_video.gif")
    assert 1 <= gif.n_frames <= 30 and (out / "table2_epoch_000002_video_frame0000.png").is_file()


class _FastScripted(ScriptedSource):
    """The scripted controller on physics of 2 steps per decision: 60 decisions a second."""

    def env_config(self, overrides):
        return env_config(EnvConfig.from_dict({"sim": {"substeps": 2}}), overrides)


class _Limp(ScriptedSource):
    """A hand that never moves: every object falls out once the hold lets it go."""

    def __call__(self, td):
        td.set("action", torch.zeros(td.batch_size[0], 23, device=td.device))
        return td


def test_play_keeps_time_in_the_policys_own_decisions(tmp_path):
    out = tmp_path / "fast"
    result = play(_FastScripted(), "sine", seconds=1.0, worlds=1, device="cpu", settle=0.5, video=out / "s.gif")
    assert result["decisions"] == 60 and result["decision_hz"] == 60.0  # 1 s of 60 Hz decisions
    np.testing.assert_allclose(result["trigger"][15][0], 0.5 + 0.4 * np.sin(2 * np.pi * 0.25 * 0.25), atol=1e-5)
    gif = Image.open(out / "s.gif")
    assert gif.n_frames == 20 and gif.info["duration"] == 50  # every 3rd decision, real time
    files = play_write(result, out)
    rows = list(csv.DictReader(files[1].read_text().splitlines()))
    assert rows[30]["time_s"] == "0.5000"


def test_a_replay_shows_how_an_episode_ends_and_marks_the_next_where_the_csv_does(tmp_path, monkeypatch):
    shown = []  # per capture: the object's distance from where its episode's first frame showed it
    capture = ReplayRecorder.capture

    def spy(self, trigger, grip_kgf, new_episode=False):
        s = self.renderer.sim
        p = quat_apply_inv(s.wrist_quat_w[0].double(), (s.object_pos_w[0] - s.wrist_pos_w[0]).double())
        if new_episode or not shown:
            self._first = p
        shown.append((new_episode, float((p - self._first).norm())))
        return capture(self, trigger, grip_kgf, new_episode)

    monkeypatch.setattr(ReplayRecorder, "capture", spy)
    result = play(_Limp(), "ramp", seconds=3.0, worlds=1, device="cpu", keyframes=1, keyframe_stem=tmp_path / "k")
    starts = [t for t, row in enumerate(result["episode_start"]) if row[0]]
    assert len(starts) >= 2, "the limp hand should lose its object within 3 s"
    assert [t for t, (new, _) in enumerate(shown) if new] == starts  # the recorder's restarts are the CSV's
    for t in starts[1:]:  # the last frame of a lost episode shows the object gone, not the next episode
        assert shown[t - 1][1] > 0.09, shown[t - 1]


def test_file_profiles_read_what_spreadsheets_and_play_write(tmp_path):
    def profile(text, name="p.csv", **kw):
        path = tmp_path / name
        path.write_bytes(text.encode(**kw) if kw else text.encode())
        return trigger_profile(str(path), 0).tolist()

    assert profile("0.1\n0.2\n0.3\n", encoding="utf-8-sig") == pytest.approx([0.1, 0.2, 0.3])  # byte-order mark
    assert profile('"time_s","Trigger"\n0,0.25\n0.033,0.5\n') == pytest.approx([0.25, 0.5])  # quoted, any case
    assert profile("# my trigger\n\nu\n0.5\n1\n") == pytest.approx([0.5, 1.0])  # one named column
    with pytest.raises(ValueError, match="no 'trigger' column"):
        profile("time_s,u\n0,0.5\n")
    with pytest.raises(ValueError, match="p.csv:3: not a number"):
        profile("trigger\n0.5\nhalf\n")
    played = play(ScriptedSource(), "steps", seconds=0.5, worlds=2, device="cpu", settle=0.0)
    table = play_write(played, tmp_path / "out")[1]
    again = trigger_profile(str(table), 0)  # play's own CSV (two worlds): world 0's rows, once each
    np.testing.assert_allclose(again.numpy(), np.asarray(played["trigger"])[:, 0], atol=1e-5)
    ramp = tmp_path / "ramp.csv"
    ramp.write_text("0.5\n")
    assert profile_name(str(ramp)) == "ramp_file" and profile_name("ramp") == "ramp"


@pytest.mark.parametrize("decisions", [3, 4, 5, 300])
def test_a_ramp_reaches_full_trigger_and_ends_at_zero(decisions):
    u = trigger_profile("ramp", decisions)
    assert float(u[0]) == 0.0 and float(u[-1]) == 0.0 and len(u) == decisions
    assert float(u.max()) == 1.0
    assert (u.diff()[: int(u.argmax())] > 0).all() and (u.diff()[int(u.argmax()) :] < 0).all()


def test_a_replay_replaces_the_key_frames_of_an_earlier_one(tmp_path):
    old = tmp_path / "r_frame0099.png"
    Image.new("RGB", (4, 4)).save(old)
    other = tmp_path / "other_frame0001.png"
    Image.new("RGB", (4, 4)).save(other)
    sim = HandSimulator(SimConfig(num_worlds=1, device="cpu", seed=3))
    rec = ReplayRecorder(sim, 2, 10.0, keyframes=1, keyframe_stem=tmp_path / "r", cfg=ReplayConfig(width=64, height=64))
    sim.step(torch.zeros(1, 23))
    rec.capture(0.0, 0.0)
    assert [f.name for f in rec.close()] == ["r_frame0000.png"]
    assert not old.exists() and other.exists()  # only this replay's own stem


# ----------------------------------------------------------------------------- live viewer
@pytest.fixture(scope="module")
def live():
    """A live viewer of the scripted controller (paused, box, trigger 0) running on a thread, and a
    Chromium page on it."""
    from playwright.sync_api import sync_playwright

    from forcegrip_rl.viz.live import LiveViewer, ViewConfig

    if shutil.which(CHROMIUM) is None:
        pytest.fail("the live-viewer tests need Debian's chromium: apt-get install chromium")
    viewer = LiveViewer(ScriptedSource(), ViewConfig(port=0, obj="box", paused=True, seed=1))
    thread = threading.Thread(target=viewer.run, daemon=True)
    thread.start()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1100, "height": 720})
        page.goto(viewer.url)
        page.wait_for_selector("canvas", timeout=60_000)
        yield SimpleNamespace(viewer=viewer, page=page, thread=thread)
        browser.close()
    viewer.stop()
    thread.join(timeout=30)
    viewer.close()


def _scene(page) -> np.ndarray:
    """The 3D canvas left of the control panel, as an RGB array."""
    shot = np.asarray(Image.open(BytesIO(page.screenshot())).convert("RGB"))
    panel = page.get_by_text("trigger u").bounding_box()
    return shot[60:, : int(panel["x"]) - 40]


def _wait(condition, seconds: float, what: str) -> None:
    end = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {seconds} s waiting for {what}")
        time.sleep(0.1)


def test_live_viewer_page_shows_the_hand_and_the_slider_closes_it(live, tmp_path):
    v, page = live.viewer, live.page
    _wait(lambda: _not_background(_scene(page)) > 0.1, 60, "the scene to appear in the page")
    time.sleep(1.0)
    open_hand = _scene(page)
    assert v.decisions == 0  # paused
    page.get_by_role("slider").focus()
    page.keyboard.press("End")  # trigger u = 1 through the page
    _wait(lambda: v.trigger == 1.0, 20, "the slider's value to reach the viewer")
    page.get_by_label("Pause").click()
    _wait(lambda: v.decisions >= 30, 60, "30 decisions")
    # the trigger the policy acts on is the slider's, from the first decision after it moved
    assert all(seen == 1.0 for seen, _, _ in list(v.history)[1:])
    assert float(v.observation["trigger"].reshape(-1)[0]) == 1.0
    _wait(lambda: "target 10.0 kgf" in page.inner_text("body"), 20, "the panel to show the new target")
    closed = _scene(page)
    assert _not_background(closed) > 0.1
    assert _changed(open_hand, closed) > 0.03, "the closed hand looks like the open one"
    Image.fromarray(open_hand).save(tmp_path / "open.png")  # for a person to look at (pytest's tmp dir)
    Image.fromarray(closed).save(tmp_path / "closed.png")


def test_live_viewer_object_menu_rebuilds_the_world(live):
    v, page = live.viewer, live.page
    page.get_by_label("object", exact=True).click()
    page.get_by_role("option", name="can", exact=True).click()
    # a new simulator: over 60 s was once seen on 2 shared cores
    _wait(lambda: v.obj == "can", 180, "the can world")
    sim = v.sim
    assert int(sim.object_type[0]) == 2 and torch.allclose(sim.object_size[0], torch.tensor(CAN_SIZE))


def test_paused_live_viewer_still_builds_the_object_asked_for():
    """A paused viewer (no decisions) applies the page's requests: the new object's world is built."""
    from forcegrip_rl.viz.live import LiveViewer, ViewConfig

    viewer = LiveViewer(ScriptedSource(), ViewConfig(port=0, obj="box", paused=True, seed=1))
    thread = threading.Thread(target=viewer.run, daemon=True)
    thread.start()
    try:
        viewer.set_object("can")
        _wait(lambda: viewer.obj == "can", 120, "the can world while paused")
        assert viewer.decisions == 0 and int(viewer.sim.object_type[0]) == 2
    finally:
        viewer.stop()
        thread.join(timeout=30)
        viewer.close()


def test_live_viewer_api_trigger_is_seen_at_the_next_decision(live):
    v = live.viewer
    v.stop()
    live.thread.join(timeout=30)
    v.set_trigger(0.3)
    assert float(v.observation["trigger"].reshape(-1)[0]) != pytest.approx(0.3)
    v.step()
    assert float(v.observation["trigger"].reshape(-1)[0]) == pytest.approx(0.3)
    assert v.history[-1][0] != pytest.approx(0.3)  # the decision just made still acted on the old value
    v.step()
    assert v.history[-1][0] == pytest.approx(0.3) and v.history[-1][1] == pytest.approx(3.0)
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        v.set_trigger(1.5)
    # trigger 0: the controller lets go, the can falls out of the hand and a new episode starts
    v.set_trigger(0.0)
    restarts = v.restarts
    for _ in range(120):
        v.step()
        if v.restarts > restarts:
            break
    assert v.restarts == restarts + 1
    assert bool(v.observation["held"].all()) and int(v.observation["step_count"].reshape(-1)[0]) == 0
    v.request_reset()
    v.step()
    assert int(v.observation["step_count"].reshape(-1)[0]) == 1  # reset, then one decision
    # wrist motion: the wrist moves off its start (the world origin), the page's origin follows it,
    # and no episode outlasts training's 3 s
    v.set_trigger(0.7)
    v.set_wrist_motion(True)
    moved, steps = [], []
    for _ in range(360):  # four episodes or more: the motion is a random draw (how far it goes varies)
        v.step()
        wrist = v.sim.wrist_pos_w[0].double()
        steps.append(int(v.observation["step_count"].reshape(-1)[0]))
        if wrist.norm() > 1e-4:
            moved.append((float(wrist.norm()), float((wrist - v.origin).norm())))
    assert max(m[0] for m in moved) > 5e-3
    assert all(shown < away for away, shown in moved)  # shown nearer the page's origin than it is
    assert max(steps) <= 90


@pytest.mark.parametrize("kind", ["checkpoint", "onnx"])
def test_live_viewer_runs_a_checkpoint_and_its_onnx_export(kind, smoke_run, tmp_path):
    from forcegrip_rl.viz.live import LiveViewer, ViewConfig

    policy = smoke_run
    if kind == "onnx":
        policy = tmp_path / "p.onnx"
        assert export_main(["--checkpoint", str(smoke_run), "--out", str(policy), "--no-check"]) == 0
    viewer = LiveViewer(load_source(policy, torch.device("cpu")), ViewConfig(port=0, obj="sphere", rate=0.0))
    try:
        viewer.set_trigger(0.6)
        viewer.run(decisions=3)
        assert viewer.decisions == 3 and [round(h[0], 3) for h in viewer.history] == [0.0, 0.6, 0.6]
        assert int(viewer.sim.object_type[0]) == 0  # sphere
    finally:
        viewer.close()


def test_view_cli_help_and_bad_policy(tmp_path, capsys):
    from forcegrip_rl.recipes.view import main as view_main

    with pytest.raises(SystemExit):
        view_main(["--help"])
    out = capsys.readouterr().out
    assert "--policy" in out and "scripted" in out and "--object" in out
    assert view_main(["--policy", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
