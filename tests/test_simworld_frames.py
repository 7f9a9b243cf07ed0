"""hal.simworld's frames are made lazily: a frame looked at later shows the world as it was
when it was read (the held brick and the effector tag where the tool was then)."""

from __future__ import annotations

from armsm.sim import BUNDLED_SCENE
from hal.simworld import EffectorTag, world_from_file
from vision.render import truth_for


def _grip_first_brick(world):
    arm, b = world.arm, world.scene.bricks[0]
    top = world.scene.table_z_mm + b.height_mm
    arm.wait(arm.move_to(b.x_mm, b.y_mm, top - 4.0, 0.0, mode="movj"))
    arm.wait(arm.gripper("close"))
    assert arm.held == 0


def test_a_frame_looked_at_later_shows_the_moment_it_was_read():
    world = world_from_file(BUNDLED_SCENE, arm_repeatability_mm=0.5)
    world.effector_tag = EffectorTag(9, 30.0, (22.0, 3.0, 4.0), 90.0)
    _grip_first_brick(world)
    world.arm.move_to(200.0, 60.0, 40.0, 30.0, mode="movj")  # carry it away
    frames, then = [], []
    for _ in range(12):  # during the motion and after it
        frames.append(world.camera.read())
        then.append(truth_for(world.scene_now(), world.camera_model))
    world.arm.wait(world.arm.gripper("open"))  # the world moves on: the brick is put down
    world.arm.wait(world.arm.move_to(180.0, -40.0, 30.0, 0.0, mode="movj"))
    seen = [f.truth for f in frames]
    assert seen == then
    bricks = [t["bricks"][0]["world"] for t in seen]
    assert bricks[0] != bricks[-1]  # the held brick moved with the tool between the frames
    tags = [[t for t in s["tags"] if t["id"] == 9][0]["center"] for s in seen]
    assert tags[0] != tags[-1]  # and so did the effector tag


def test_frames_of_an_idle_world_are_the_scene_itself():
    world = world_from_file(BUNDLED_SCENE)
    frame = world.camera.read()
    assert frame.truth == truth_for(world.scene, world.camera_model)
    assert frame.size == (world.camera_model.width, world.camera_model.height)
