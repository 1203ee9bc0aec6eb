"""`harvest record`'s report: derived Foxglove views skipped (the Foxglove thread behind) are reported apart from
recorded data lost; it said "dropped 202" when only views were skipped and no recorded data was lost."""

from __future__ import annotations

from harvest_record.cli import format_record_report
from harvest_record.constants import DROP_DERIVED_BEHIND, DROP_DERIVED_ERROR, DROP_QUEUE_FULL
from harvest_record.recorder import RecordReport

RGBD = "harvest/panda0/camera/wrist/rgbd"
JS = "harvest/panda0/arm/joint_state"


def _report(rgbd_lost: int = 0) -> RecordReport:
    rep = RecordReport(files=["o.mcap"], duration_s=10.0)
    rep.received = {RGBD: 50 + rgbd_lost, JS: 1000}
    rep.written = {RGBD: 50, JS: 1000, f"{RGBD}/foxglove/image": 20}
    rep.bytes_written = {RGBD: 50_000_000, JS: 100_000, f"{RGBD}/foxglove/image": 1_000_000}
    rep.dropped = {"foxglove": {DROP_DERIVED_BEHIND: 200, DROP_DERIVED_ERROR: 2}}
    if rgbd_lost:
        rep.dropped[RGBD] = {DROP_QUEUE_FULL: rgbd_lost}
    return rep


def test_skipped_views_are_not_lost_data():
    d = _report().to_dict()
    assert d["messages_dropped"] == 0 and _report().total_dropped == 0
    assert d["views_skipped"] == 202
    assert d["views_skipped_by_reason"] == {DROP_DERIVED_BEHIND: 200, DROP_DERIVED_ERROR: 2}
    assert "foxglove" not in d["topics"]  # not a topic of the file
    text = format_record_report(d)
    assert "lost 0," in text and "dropped 202" not in text
    assert "skipped 202 derived Foxglove views (foxglove_behind 200, foxglove_error 2)" in text
    assert "no data was lost" in text


def test_lost_data_is_still_reported():
    d = _report(rgbd_lost=3).to_dict()
    assert d["messages_dropped"] == 3 and d["topics"][RGBD]["dropped"] == {DROP_QUEUE_FULL: 3}
    assert d["views_skipped"] == 202
    assert "lost 3," in format_record_report(d)
