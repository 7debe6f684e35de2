"""The robot's own camera: -I renders what the robot sees, at the size, zoom and mode J set."""

import numpy as np

from testbed.robots.firmware import EmulatedFirmware
from testbed.robots.onboard_camera import ROBOT_COLOURS, WALL_RGB, decode_rgb565, render_rgb
from testbed.robots.world import World

BT = 10 / 115200


def image_of(fw, t=0.0):
    fw.outputs.clear()
    fw.feed(b"\xb7\x00", t, BT)
    out = b"".join(d for _, d in fw.outputs)
    mode, width, height = out[0], out[1], out[2]
    if mode == 0:
        return np.frombuffer(out[3:], np.uint8).reshape(height, width)
    return decode_rgb565(out[3:], width, height)


def test_a_robot_ahead_shows_in_its_colour_in_the_middle_and_the_wall_behind_it():
    # robot 0 at the centre facing +x; robot 1 (green) 35 cm ahead; the arena wall 50 cm ahead
    world = World(np.array([[0.0, 0.0, 0.0], [0.35, 0.0, 0.0]]))
    fw = EmulatedFirmware(world, 0, "epuck1", byte_time=BT, power_on_time=None)
    fw.feed(b"J,1,40,30,8\r", 0.0, BT)
    img = image_of(fw).astype(int)
    centre = img[15, 20]
    assert np.abs(centre - np.array(ROBOT_COLOURS[1]) // 8 * 8).max() <= 8    # RGB565 rounding
    # at the image's edge columns (off the other robot) the row above the horizon is wall
    assert np.abs(img[13, 0] - np.array(WALL_RGB) // 8 * 8).max() <= 8
    # the bottom row is floor, lighter the nearer
    assert img[29, 20].sum() > 0 and not np.array_equal(img[29, 20], img[13, 0])


def test_turning_away_changes_the_view_and_grey_mode_has_one_byte_per_pixel():
    world = World(np.array([[0.0, 0.0, 0.0], [0.15, 0.0, 0.0]]))
    facing = render_rgb(world, 0, 0.0, 40, 30, 4)
    world2 = World(np.array([[0.0, 0.0, np.pi], [0.15, 0.0, 0.0]]))
    away = render_rgb(world2, 0, 0.0, 40, 30, 4)
    green = (facing == ROBOT_COLOURS[1]).all(axis=-1).sum()
    assert green > 50 and (away == ROBOT_COLOURS[1]).all(axis=-1).sum() == 0
    world3 = World(np.array([[0.0, 0.0, 0.0], [0.35, 0.0, 0.0]]))
    fw = EmulatedFirmware(world3, 0, "epuck2", byte_time=BT, power_on_time=None)
    fw.feed(b"J,0,60,50,8\r", 0.0, BT)
    grey = image_of(fw)
    assert grey.shape == (50, 60) and grey.std() > 0


def test_zoom_narrows_the_field_of_view():
    world = World(np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]]))
    wide = render_rgb(world, 0, 0.0, 40, 30, 8)
    narrow = render_rgb(world, 0, 0.0, 40, 30, 2)
    colour = ROBOT_COLOURS[1]
    assert (narrow == colour).all(axis=-1).sum() > (wide == colour).all(axis=-1).sum()


def test_nothing_is_rendered_unless_an_image_is_asked_for():
    world = World(np.array([[0.0, 0.0, 0.0]]))
    fw = EmulatedFirmware(world, 0, "epuck1", byte_time=BT, power_on_time=None)
    fw.feed(b"\xbc\x10\x00\x10\x00\xaf\xb2\xb3\x00N\rJ,1,20,20,2\rI\r", 0.0, BT)
    assert fw.images_sent == 0
    image_of(fw)
    assert fw.images_sent == 1


def test_wifi_image_shows_the_robot_in_view_and_costs_nothing_unless_asked(monkeypatch):
    from testbed.robots import codec, onboard_camera
    from testbed.robots.wifi import WifiFirmware

    # robot 1 at the centre facing +x; robot 2 (green) 25 cm ahead, a little to the left
    world = World(np.array([[0.0, 0.0, 0.0], [0.25, 0.05, 0.0]]))
    fw = EmulatedFirmware(world, 0, "epuck2", byte_time=BT, power_on_time=None)
    wifi = WifiFirmware(fw)
    calls = []
    real = onboard_camera.render_rgb
    monkeypatch.setattr(onboard_camera, "render_rgb", lambda *a, **k: calls.append(a) or real(*a, **k))
    stop = codec.Actuators(left=0, right=0)
    replies = wifi.feed(codec.wifi_packet(stop, image=False, sensors=True), 0.0)
    assert [r[0] for r in replies] == [codec.WIFI_SENSORS_REPLY] and calls == []
    (reply,) = wifi.feed(codec.wifi_packet(stop, image=True, sensors=False), 0.1)
    assert reply[0] == codec.WIFI_IMAGE_REPLY and len(reply) == 1 + codec.WIFI_IMAGE_SIZE == 1 + 160 * 120 * 2
    # the selector-15 window: the whole 640 x 480 array sub-sampled by 4
    assert calls and calls[-1][3:6] == (160, 120, 4)
    img = decode_rgb565(reply[1:], 160, 120).astype(int)
    green = (np.abs(img - np.array(ROBOT_COLOURS[1]) // 8 * 8).max(axis=-1) <= 8)
    assert green.sum() > 100
    columns = np.nonzero(green.any(axis=0))[0]
    assert columns.mean() < 80                       # left of the image's centre, as it is of the robot
    # the image follows the pose: robot 1 facing the other way does not see robot 2
    world2 = World(np.array([[0.0, 0.0, np.pi], [0.25, 0.05, 0.0]]))
    away = WifiFirmware(EmulatedFirmware(world2, 0, "epuck2", byte_time=BT, power_on_time=None))
    (reply,) = away.feed(codec.wifi_packet(stop, image=True, sensors=False), 0.0)
    img = decode_rgb565(reply[1:], 160, 120).astype(int)
    assert (np.abs(img - np.array(ROBOT_COLOURS[1]) // 8 * 8).max(axis=-1) <= 8).sum() == 0
