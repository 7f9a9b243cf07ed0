"""``MachineBase.routes``: the table ``fire`` uses instead of transitions' trigger gives the
state transitions' HierarchicalMachine itself reaches, for every state, trigger and condition
outcome of every machine."""

from __future__ import annotations

import itertools

import pytest
from transitions.extensions import HierarchicalMachine

from armsm.armcal import ArmCalibration
from armsm.bus.camera import CameraNode
from armsm.core import MachineBase
from armsm.handeye import HandEyeCalibration
from armsm.pick import PickAndPlace
from armsm.track import TrackAndGrasp
from hal.clock import ManualClock
from hal.fake import FakeArm

MACHINES = [PickAndPlace, TrackAndGrasp, ArmCalibration, HandEyeCalibration, CameraNode]


def _conditions(cls: type[MachineBase]) -> list[str]:
    names = set()
    for t in list(cls.TRANSITIONS) + list(cls.COMMON_TRANSITIONS):
        if isinstance(t, dict):
            for key in ("conditions", "unless"):
                v = t.get(key, ())
                names.update([v] if isinstance(v, str) else v)
    return sorted(names)


class _Probe:
    """A model whose condition methods answer as told (transitions calls them by name)."""

    def __init__(self, answers: dict[str, bool]) -> None:
        for name, value in answers.items():
            setattr(self, name, lambda value=value: value)


def _by_table(cls: type[MachineBase], probe: _Probe, state: str, trigger: str) -> str | None:
    for dest, conds, unless in cls.routes().get((state, trigger), ()):
        if all(getattr(probe, c)() for c in conds) and not any(getattr(probe, c)()
                                                              for c in unless):
            return dest
    return None


@pytest.mark.parametrize("cls", MACHINES, ids=lambda c: c.__name__)
def test_routes_match_transitions_for_every_state_trigger_and_condition(cls):
    assert cls.routes() is not None  # plain tables: the fast path is the one in use
    triggers = sorted({t["trigger"] if isinstance(t, dict) else t[0]
                       for t in list(cls.TRANSITIONS) + list(cls.COMMON_TRANSITIONS)})
    conds = _conditions(cls)
    checked = 0
    for values in itertools.product([False, True], repeat=len(conds)):
        probe = _Probe(dict(zip(conds, values, strict=True)))
        hsm = HierarchicalMachine(
            model=probe, states=cls.STATES,
            transitions=list(cls.TRANSITIONS) + list(cls.COMMON_TRANSITIONS),
            initial=cls.INITIAL, auto_transitions=False, ignore_invalid_triggers=True)
        for state in cls.state_names():
            for trigger in triggers:
                hsm.set_state(state)
                moved = probe.trigger(trigger)
                want = probe.state if moved else None
                assert _by_table(cls, probe, state, trigger) == want, (state, trigger, values)
                checked += 1
    assert checked >= len(cls.state_names()) * len(triggers)


def test_fire_from_the_table_logs_what_transitions_would():
    arm = FakeArm(clock=ManualClock())
    m = PickAndPlace(arm, None)
    assert m.fire("green", "go")
    assert m.state == "perceiving"
    assert not m.fire("homed")  # no such transition from here: nothing logged
    assert m.fire("perceived")
    assert m.fire("next_grip")  # into a nested state
    assert m.state == "executing_grip" and m.is_executing_grip()
    assert m.fire("next_grip")  # a self-transition re-enters (logged)
    assert m.fire("finished")  # from the parent's transition
    assert m.state == "done"
    m.stop()
    assert m.state == "stopped"
    assert not m.fire("fault", "x")  # unless stopped
    assert m.log.states() == ["waiting", "perceiving", "planning", "executing_grip",
                              "executing_grip", "done", "stopped"]


def test_tables_with_callbacks_go_through_transitions():
    calls = []

    class WithCallback(MachineBase):
        INITIAL = "a"
        STATES = ["a", "b", "fault", "stopped"]
        TRANSITIONS = [{"trigger": "go", "source": "a", "dest": "b", "after": "noted"}]

        def noted(self) -> None:
            calls.append(self.state)

    assert WithCallback.routes() is None
    m = WithCallback(ManualClock())
    assert m.fire("go")
    assert m.state == "b" and calls == ["b"]
    assert not m.fire("go")


def test_every_machine_takes_its_tables_from_armsm_tables():
    """One declaration per machine (``armsm.tables``), and the class uses that very one."""
    from armsm.tables import TABLES
    from armsm.view.preview import Preview

    classes = {cls.NAME: cls for cls in [*MACHINES, Preview]}
    assert set(classes) == set(TABLES)
    for name, table in TABLES.items():
        cls = classes[name]
        assert cls.STATES is table.STATES and cls.TRANSITIONS is table.TRANSITIONS
        assert (cls.INITIAL, cls.__name__) == (table.INITIAL, table.CLASS)
        assert cls.COMMON_TRANSITIONS == table.COMMON_TRANSITIONS
        assert cls.state_names() == table.state_names()

