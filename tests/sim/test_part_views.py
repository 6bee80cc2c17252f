"""Part views: the part dropped where physics puts it (not in its socket, at rest), the arm moved there
by its servo, each frame labelled with where the part is at that frame."""

import numpy as np
import pytest

from services.robot_bridge.sim import placements
from services.robot_bridge.sim.part_views import TCP_HEIGHT_M, TCP_OFFSET_M, views


@pytest.mark.parametrize("task", ["ram", "cpu"])
def test_a_scene_shows_the_part_at_rest_off_its_socket_from_drawn_poses(cell, task):
    found = views(cell, task, placements.sample("train", 3), np.random.default_rng(3), 3, ("wrist", "side"), 64)
    truth = cell.truth()
    assert found and truth["component_out_of_seat"] and truth["component_at_rest"]
    assert not truth["component_touched"]
    np.testing.assert_allclose(found[-1].part_position, truth["component_pose"][:3], atol=1e-9)
    for v in found:
        assert {c: im.shape for c, im in v.images.items()} == {"wrist": (64, 64, 3), "side": (64, 64, 3)}
        offset = v.tcp[:3] - v.part_position
        # the arm got where it was sent (within what a part it brushed may have moved since the draw)
        assert np.linalg.norm(offset[:2]) < TCP_OFFSET_M + 0.05 and offset[2] < TCP_HEIGHT_M[1] + 0.05
        assert np.linalg.norm(v.tcp[:3] - v.commanded_tcp[:3]) < 0.01
    again = views(cell, task, placements.sample("train", 3), np.random.default_rng(3), 3, ("wrist", "side"), 64)
    np.testing.assert_allclose(again[0].part_position, found[0].part_position, atol=1e-6)  # seeded
