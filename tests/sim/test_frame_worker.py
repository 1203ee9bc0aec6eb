"""Frames rendered off the physics thread, from a copy of the state, are the frames the scene itself renders."""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("mujoco")


def test_worker_renders_the_snapshot_not_the_live_state():
    from harvest_sim.frame_worker import Capture, FrameWorker
    from harvest_sim.scene import HOME_VIEW_FRUIT_BOX, HarvestScene
    from harvest_sim.tree import TreeConfig

    scene = HarvestScene.from_seed(3, tree=TreeConfig(n_fruits=1, fruit_box=HOME_VIEW_FRUIT_BOX))
    got: list = []
    done = threading.Event()

    def publish(fr):
        got.append(fr)
        done.set()

    worker = FrameWorker(publish, nice=5)
    try:
        cap = Capture(
            scene_id=1,
            model=scene.model,
            data=None,
            camera_name=scene.camera_name,
            camera_id=scene.camera_id,
            intrinsics=scene.intrinsics,
            shadows=False,
            fruit_handles=scene.fruit_handles,
            noise_cfg=scene.cfg.depth_noise,
            noise_seed=(),
            stamp_ns=123,
            seq=7,
            with_truth=True,
        )
        worker.prepare(cap)
        cap.data, cap.noise_seed = scene.snapshot(), (3, 3, 0)
        assert worker.submit(cap)
        assert not worker.submit(cap) or worker.frames == 1  # one frame in flight at a time
        scene.set_joint_targets(scene.home_q + 0.3)  # the live state moves on while the copy renders
        scene.step(200)
        assert done.wait(30) and worker.wait_idle(30)
    finally:
        worker.close()
    fr = got[0]
    assert fr.capture.seq == 7 and fr.capture.stamp_ns == 123
    # the same state rendered by the scene itself (its own renderer): identical colour, same depth noise seed
    ref = HarvestScene.from_seed(3, tree=TreeConfig(n_fruits=1, fruit_box=HOME_VIEW_FRUIT_BOX))
    rgb, depth_mm, _ = ref.render_rgbd()
    assert np.array_equal(rgb, fr.rgb)
    assert np.array_equal(depth_mm, fr.depth_mm)
    [view] = fr.views
    assert view.amodal is not None and view.visible_px > 0
    ref.close()
    scene.close()
