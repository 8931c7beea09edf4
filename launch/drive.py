"""``gridcourier drive``, composed: the simulated robot among the walls of the course's own floor plan.

A course imported from a floor plan records its image; the simulator's walls are that image's
pixels (as map_server reads them, with the thresholds of the map's YAML where it lies beside the
image; unknown counts as a wall), not the course's cells, which are inflated by the robot.
Reading an image takes numpy (:mod:`rl.mapfile`), which the robot side never imports: this is
where the two meet.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gridcourier.errors import CourseError, MapError
from gridcourier.grid import Course
from gridcourier.rl.mapfile import MapInfo, occupancy, read_image, read_map_yaml
from gridcourier.runtime.cli import cmd_drive as drive_on
from gridcourier.runtime.hardware.sim_world import SimWorld


def floor_plan_world(course: Course, course_file: str) -> SimWorld:
    """The walls of ``course``'s floor plan where it names one, else of its obstacle cells."""
    frame = course.frame
    if frame is None or frame.image is None or frame.resolution_m is None:
        return SimWorld.of_course(course)
    image = Path(course_file).resolve().parent / frame.image
    try:
        info = MapInfo(image=image, resolution_m=frame.resolution_m, origin=frame.origin)
        for yaml in (image.with_suffix(".yaml"), image.with_suffix(".yml")):
            # the map's own thresholds where its YAML lies beside it (a course records no thresholds)
            if yaml.is_file() and (found := read_map_yaml(yaml)).image.resolve() == image.resolve():
                info = found
                break
        free, _ = occupancy(read_image(image), info)
    except MapError as exc:
        raise CourseError(f"the course's floor plan {frame.image!r:.80}: {exc}") from None
    height, width = free.shape
    walls = (~free).astype("uint8")
    return SimWorld.of_course(course, (width, height, [walls[i].tobytes() for i in range(height)]))


def cmd_drive(args: argparse.Namespace) -> int:
    """``gridcourier drive``: drive one plan on the simulated robot, among its floor plan's walls."""
    return drive_on(args, floor_plan_world)
