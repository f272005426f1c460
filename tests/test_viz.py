"""Seeing the hand: rendered replays (Newton's ray-traced camera on the CPU) and the live browser
viewer, driven through the page in Debian's headless Chromium."""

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
from forcegrip_rl.envs.config import CAN_SIZE
from forcegrip_rl.recipes.evaluate import main as evaluate_main
from forcegrip_rl.recipes.export import main as export_main
from forcegrip_rl.recipes.play import main as play_main
from forcegrip_rl.recipes.ppo import train
from forcegrip_rl.recipes.sources import ScriptedSource, load_source
from forcegrip_rl.sim import HandSimulator, SimConfig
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
    sim = SimpleNamespace(
        spec=spec,
        body_pos_w=torch.zeros(1, spec.num_bodies, 3),
        body_quat_w=torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(1, spec.num_bodies, 4),
        wrist_quat_w=torch.tensor([[0.0, 0.0, 0.0, 1.0]]),
        object_pos_w=torch.tensor([[-0.08, -0.05, 0.0]]),
        contact_force=force,
    )
    starts, tips, mag = force_arrows(sim, 0, scale=0.01)
    np.testing.assert_allclose(mag, [5.0 if c == 7 else 0.0 for c in range(n)], atol=1e-6)
    np.testing.assert_allclose(starts[7] - tips[7], [0.0, 0.03, 0.04], atol=1e-9)  # 1 cm per N, along the force
    a, b = spec.capsule_start[7], spec.capsule_end[7]  # body frames = world frame here
    axis = a + np.clip(np.dot(sim.object_pos_w[0].numpy() - a, b - a) / np.dot(b - a, b - a), 0, 1) * (b - a)
    # the tip is on the collider's surface, on the side the force pushes it away from
    np.testing.assert_allclose(tips[7], axis - spec.capsule_radius[7] * np.array([0.0, 0.6, 0.8]), atol=1e-9)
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
    # the contact-force arrows are drawn where the sensor reports a force
    red = lambda img: int(((img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] < 90)).sum())
    before = rec.renderer.render()
    sim.contact_force[0, 10] = torch.tensor([0.0, 20.0, 0.0])
    assert red(rec.renderer.render()) > red(before) + 20
    files = rec.close()
    assert [f.name for f in files] == ["r_frame0000.png", "r_frame0023.png", "r.mp4"]
    video = imageio.mimread(tmp_path / "r.mp4")
    assert len(video) == 24 and video[0].shape == (320, 320, 3)
    np.testing.assert_array_equal(np.asarray(Image.open(files[1]).convert("RGB")), frames[-1])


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
