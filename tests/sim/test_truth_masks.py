"""`harvest run sim --gt-masks`: every frame's ground-truth masks on sim/masks, with the frame's seq and stamp."""

from __future__ import annotations

import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_ground_truth_masks_follow_the_frames(router_endpoint, client_session):
    from harvest_core.keys import stream
    from harvest_core.masks import decode_mask
    from harvest_core.pubsub import TypedSubscriber
    from harvest_core.service import run_service
    from harvest_core.session import ZenohSettings
    from harvest_sim.service import SPEC, SimConfig

    cfg = SimConfig(
        zenoh=ZenohSettings(connect=[router_endpoint]),
        robot_id="gt",
        seed=5,
        time_scale=0.0,
        frame_rate_hz=5.0,
        n_fruits=1,
        occlusion_levels=["medium"],
        gt_masks=True,
    )
    fr, ms, gt = stream("rgbd"), stream("sim_masks"), stream("sim_truth")
    frames = TypedSubscriber(client_session, fr.key("gt"), fr.message, fr.delivery, capacity=64)
    truth = TypedSubscriber(client_session, ms.key("gt"), ms.message, ms.delivery, capacity=64)
    poses = TypedSubscriber(client_session, gt.key("gt"), gt.message, gt.delivery, capacity=64)
    stop = threading.Event()
    th = threading.Thread(target=run_service, args=(SPEC, cfg, stop), daemon=True)
    th.start()
    try:
        got_f, got_t, got_p = {}, {}, {}
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(set(got_f) & set(got_t)) < 3:
            if (f := frames.recv(timeout=0.1)) is not None:
                got_f[f.message.header.seq] = f.message
            if (t := truth.recv(timeout=0.1)) is not None:
                got_t[t.message.header.seq] = t.message
            while (p := poses.recv(timeout=0.0)) is not None:
                got_p[p.message.header.seq] = p.message
        common = sorted(set(got_f) & set(got_t))
        assert len(common) >= 3, f"frames {sorted(got_f)}, truth {sorted(got_t)}"
        for seq in common:
            f, t = got_f[seq], got_t[seq]
            assert t.header.stamp_ns == f.header.stamp_ns
            [inst] = t.instances
            assert inst.instance_id == 0 and inst.score == 1.0
            assert 0.2 < inst.occlusion_ratio <= 0.5
            amodal = decode_mask(inst.amodal_mask, t.image_height, t.image_width)
            visible = decode_mask(inst.visible_mask, t.image_height, t.image_width)
            assert not (visible & ~amodal).any()
            assert abs((1 - visible.sum() / amodal.sum()) - inst.occlusion_ratio) < 1e-6
        # sim/truth: the fruit poses of each captured frame, with its stamp and seq, no masks
        both = sorted(set(got_f) & set(got_p))
        assert len(both) >= 2, f"frames {sorted(got_f)}, truth poses {sorted(got_p)}"
        for seq in both:
            p = got_p[seq]
            assert p.header.stamp_ns == got_f[seq].header.stamp_ns and p.frame_seq == seq
            [fruit] = p.fruits
            assert fruit.radii_m.x > 0 and not fruit.HasField("amodal_mask")
    finally:
        stop.set()
        th.join(timeout=20)
        frames.close()
        truth.close()
    assert not th.is_alive()
