"""Frames rendered off the physics thread, from a copy of the state, are the frames the scene itself renders."""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # render processes and threads (about 3 s each)

pytest.importorskip("mujoco")


@pytest.mark.parametrize("subprocess", [True, False], ids=["render-process", "render-thread"])
def test_worker_renders_the_snapshot_not_the_live_state(subprocess):
    from harvest_sim.frame_worker import Capture, FrameWorker
    from harvest_sim.scene import HOME_VIEW_FRUIT_BOX, HarvestScene
    from harvest_sim.tree import TreeConfig

    scene = HarvestScene.from_seed(3, tree=TreeConfig(n_fruits=1, fruit_box=HOME_VIEW_FRUIT_BOX))
    got: list = []
    done = threading.Event()

    def publish(fr):
        got.append(fr)
        done.set()

    worker = FrameWorker(publish, nice=5, subprocess=subprocess)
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


def test_a_render_process_that_dies_is_counted_and_replaced():
    """A crashed render child costs one frame (counted as a failure), never the stream: the next frame renders."""
    from harvest_sim.frame_worker import Capture, FrameWorker
    from harvest_sim.scene import HOME_VIEW_FRUIT_BOX, HarvestScene
    from harvest_sim.tree import TreeConfig

    scene = HarvestScene.from_seed(3, tree=TreeConfig(n_fruits=1, fruit_box=HOME_VIEW_FRUIT_BOX))
    got: list = []
    worker = FrameWorker(got.append, subprocess=True)

    def capture(seq: int) -> Capture:
        return Capture(1, scene.model, scene.snapshot(), scene.camera_name, scene.camera_id, scene.intrinsics,
                       False, scene.fruit_handles, scene.cfg.depth_noise, (3, 3, seq), seq, seq, False)  # fmt: skip

    try:
        assert worker.submit(capture(0)) and worker.wait_idle(60)
        assert worker.frames == 1 and worker.failures == 0
        worker._remote._proc.kill()  # the GL driver crashed, say
        worker._remote._proc.join(5)
        assert worker.submit(capture(1)) and worker.wait_idle(60)
        assert worker.submit(capture(2)) and worker.wait_idle(60)
    finally:
        worker.close()
    assert worker.failures <= 1 and worker.frames >= 1 + 1
    assert [fr.capture.seq for fr in got][-1] == 2
    scene.close()
