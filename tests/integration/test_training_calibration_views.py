"""The calibration's validation scenes seen from more than the default camera
(``training.embedded.train.collect_scenes(views=...)``): each extra view is a training-split random
camera, a record of its own, asked only about the objects it shows."""

from __future__ import annotations

import numpy as np

from perception.models.embedded import EmbeddedEncoder


def test_extra_views_ask_only_about_what_they_show() -> None:
    from training.embedded.train import collect_scenes

    encoder = EmbeddedEncoder()
    one = collect_scenes(encoder, [190000], "val", 2, "val", views=1)
    three = collect_scenes(encoder, [190000], "val", 2, "val", views=3)
    assert len(one) == 1 and len(three) == 3
    np.testing.assert_array_equal(one[0].segmentation, three[0].segmentation)  # view 0: the default camera
    assert [c.text for c in one[0].cases] == [c.text for c in three[0].cases]
    for record in three[1:]:
        assert not np.array_equal(record.segmentation, three[0].segmentation)
        shown = set(np.unique(record.segmentation).tolist())
        assert all(c.target_id is None or c.target_id in shown for c in record.cases)
        assert {c.text for c in record.cases if c.target_id is None} == {c.text for c in three[0].cases if c.target_id is None}
        assert record.latencies_ms == []  # latency is timed on the default camera, as the benchmark's
    assert len(three[0].latencies_ms) > 0
