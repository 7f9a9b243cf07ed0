"""Every armsm state machine's tables, as data: its states and its transitions, in transitions'
own format (a state is a name or ``{"name", "children", "initial"}``; a transition is
``[trigger, source(s), dest]`` or a dict with ``conditions``/``unless`` naming methods). The
machine classes take their ``STATES`` and ``TRANSITIONS`` from here and add the handlers
(``enter_<state>``, ``step_<state>``) by name; ``armsm graph`` and the live view draw the
diagrams from here without loading the machines (nor transitions, numpy or OpenCV), so drawing a
machine costs no more than reading this file.

Nested states have full names joined by ``SEP`` (``executing_move``); a trigger whose source
is ``*`` leaves any state. ``COMMON`` is shared by every machine: ``stop`` from anywhere, and
``fault`` from anywhere but ``stopped``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

SEP = "_"  # transitions' default nested-state separator; state names never contain it

#: every machine's own way out: stop from anywhere; fault from anywhere but stopped
COMMON: list = [
    {"trigger": "stop", "source": "*", "dest": "stopped"},
    {"trigger": "fault", "source": "*", "dest": "fault", "unless": "_is_stopped"},
]


@dataclass(frozen=True)
class MachineTable:
    """One machine's tables (the attribute names are those of ``armsm.core.MachineBase``, so
    a table and a machine class draw alike): ``NAME`` (``armsm graph NAME``), ``CLASS`` (the
    class's name), ``INITIAL``,
    ``STATES``, ``TRANSITIONS`` and the ``COMMON_TRANSITIONS`` every machine shares."""

    NAME: str
    CLASS: str  #: the machine's class (the dot diagram's name)
    INITIAL: str
    STATES: list
    TRANSITIONS: list
    COMMON_TRANSITIONS: list = field(default_factory=lambda: list(COMMON))

    def state_names(self) -> list[str]:
        """Every state, nested ones with their full name (``grasping_approach``)."""
        return state_names(self.STATES)


def state_names(states: list) -> list[str]:
    """Every state of a ``STATES`` table, nested ones with their full name."""
    out: list[str] = []

    def walk(items: list, prefix: str) -> None:
        for s in items:
            name = s if isinstance(s, str) else s["name"]
            out.append(prefix + name)
            if isinstance(s, dict) and s.get("children"):
                walk(s["children"], prefix + name + SEP)

    walk(states, "")
    return out


# -- pick and place (armsm.pick.PickAndPlace) ------------------------------------------------------
#: the states a next motion may start from (a plan runs from planning, or resumes from paused)
PICK_RUN = ["planning", "executing_move", "executing_grip", "executing_release", "paused"]
PICK = MachineTable(
    NAME="pick", CLASS="PickAndPlace",
    INITIAL="waiting",
    STATES=[
        "waiting", "perceiving", "planning",
        {"name": "executing", "children": ["move", "grip", "release"], "initial": "move"},
        "paused", "done", "homing", "fault", "stopped",
    ],
    TRANSITIONS=[
        ["green", "waiting", "perceiving"],
        ["red", ["perceiving", "planning"], "waiting"],
        ["perceived", "perceiving", "planning"],
        ["nothing", "planning", "done"],
        ["next_move", PICK_RUN, "executing_move"],
        ["next_grip", PICK_RUN, "executing_grip"],
        ["next_release", PICK_RUN, "executing_release"],
        ["pause", "executing", "paused"],
        ["finished", "executing", "done"],
        ["home", ["done", "fault"], "homing"],
        ["homed", "homing", "waiting"],
        ["recover", "fault", "homing"],
    ],
)

# -- track and grasp (armsm.track.TrackAndGrasp) ---------------------------------------------------
#: the states that follow the tag (and may lose it)
TRACK_LOOKING = ["tracking", "settling", "validating"]
TRACK = MachineTable(
    NAME="track", CLASS="TrackAndGrasp",
    INITIAL="idle",
    STATES=[
        "idle", "returning", "searching", "tracking", "settling", "validating",
        {"name": "grasping", "children": ["orient", "approach", "close", "lift"],
         "initial": "orient"},
        {"name": "placing", "children": ["carry", "release", "retreat"], "initial": "carry"},
        "fault", "stopped",
    ],
    TRANSITIONS=[
        ["start", "idle", "returning"],
        ["ready", "returning", "searching"],
        ["rest", "returning", "idle"],
        ["found", "searching", "tracking"],
        ["lost", TRACK_LOOKING, "searching"],
        ["centred", "tracking", "settling"],
        ["moved", ["settling", "validating"], "tracking"],
        ["still", "settling", "validating"],
        ["refuse", "validating", "tracking"],
        ["grasp", "validating", "grasping_orient"],
        ["approach", "grasping_orient", "grasping_approach"],
        ["grip", "grasping_approach", "grasping_close"],
        ["lift", "grasping_close", "grasping_lift"],
        ["carry", "grasping_lift", "placing_carry"],
        ["release", "placing_carry", "placing_release"],
        ["retreat", "placing_release", "placing_retreat"],
        ["placed", "placing_retreat", "returning"],
        ["recover", "fault", "returning"],
    ],
)

# -- the calibrations: visits of planned poses (armsm.visits.PoseVisits) --------------------------
#: move to the next pose, let it settle, capture, and again; after the last, return; a fault
#: ends the calibration (nothing is written)
VISITS = [
    ["arrived", "moving", "settling"],
    ["settled", "settling", "capturing"],
    ["captured", "capturing", "moving"],
    ["finished", "moving", "returning"],
    ["returned", "returning", "done"],
    ["recover", "fault", "stopped"],
]

# -- the arm calibrates the camera (armsm.armcal.ArmCalibration) -----------------------------------
ARMCAL = MachineTable(
    NAME="armcal", CLASS="ArmCalibration",
    INITIAL="idle",
    STATES=["idle", "moving", "settling", "capturing", "returning", "done", "fault", "stopped"],
    TRANSITIONS=[["start", "idle", "moving"], *VISITS],
)

# -- the wrist camera's hand-eye calibration (armsm.handeye.HandEyeCalibration) --------------------
HANDEYE = MachineTable(
    NAME="handeye", CLASS="HandEyeCalibration",
    INITIAL="idle",
    STATES=["idle", "locating", "moving", "settling", "capturing", "returning", "done", "fault",
            "stopped"],
    TRANSITIONS=[
        ["start", "idle", "locating"],
        ["located", "locating", "moving"],
        ["not_found", "locating", "returning"],
        *VISITS,
    ],
)

# -- a camera process on the bus (armsm.bus.camera.CameraNode) -------------------------------------
CAMERA = MachineTable(NAME="camera", CLASS="CameraNode", INITIAL="publishing",
                      STATES=["publishing", "fault", "stopped"], TRANSITIONS=[])

# -- a camera preview (armsm.view.preview.Preview) -------------------------------------------------
PREVIEW = MachineTable(NAME="preview", CLASS="Preview", INITIAL="previewing",
                       STATES=["previewing", "fault", "stopped"], TRANSITIONS=[])

#: every machine's tables by ``NAME``
TABLES: dict[str, MachineTable] = {t.NAME: t for t in (PICK, TRACK, ARMCAL, HANDEYE, CAMERA,
                                                         PREVIEW)}
