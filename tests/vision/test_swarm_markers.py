"""The 300-robot scenario's markers: IDs from the family and black discs of >= 20 px in view."""

import numpy as np

from testbed.loop.rendered import camera_settings
from testbed.loop.scenario import load_scenario
from testbed.loop.session import check_marker_ids
from testbed.vision import markers


def test_random_static_300_has_its_marker_ids_and_pixel_budget():
    from testbed.camera.synthetic import camera_from_settings

    s = load_scenario("random-static-300")
    assert s.n_robots == 300 and max(s.marker_ids) == 300
    check_marker_ids(s)  # IDs 1..300 of the family's 0..319
    half = s.arena.width / 2 - s.robots.wall_margin
    grid = np.linspace(-half, half, 9)
    floor = np.array([(x, y) for x in grid for y in grid])  # where robots can be, corners included
    z = markers.ROBOT_MARKER_HEIGHT
    r = markers.ROBOT_GEOMETRY.black_outer
    best = np.zeros(len(floor))  # the largest disc diameter (px) over the cameras that see it
    for spec in s.cameras:
        settings = camera_settings(s, spec)
        settings["check_view"] = False
        model = camera_from_settings(settings, seed=0).model
        for k, (x, y) in enumerate(floor):
            ring = np.array([(x + r * np.cos(a), y + r * np.sin(a), z) for a in np.linspace(0, np.pi, 8)])
            px = model.project(np.vstack([ring, 2 * np.array([x, y, z]) - ring]))
            inside = ((px >= 0) & (px < [model.width, model.height])).all()
            diameter = np.hypot(*(px[:8] - px[8:]).T).min()
            if inside:
                best[k] = max(best[k], diameter)
    assert best.min() >= 20.0, best.min()  # (24.3 px at the corners)
