"""The appliance's states and its one transition table (pytransitions).

    starting     self-test: storage writable, camera opened (or reported missing)
    idle         ready page; shutter captures, a mode hold starts calibration, a stick exports
    capturing    capture cycle in a worker; the LED ring is armed
    solving      preview then full photometric solve in a worker; a mode hold cancels
    guiding      calibration guide "pose k of K: tilt the mirror, press shutter"
    calibrating  one mirror pose captured in a worker; the LED ring is armed
    gain_guide   "lay the board flat, mirror covered (white card), press shutter"; a mode
                 hold skips the gain step (gains stay 1)
    gain_capture the white card lit by each LED, captured in a worker; the LED ring is armed
    locating     LED positions (then gains, if captured) solved in a worker; a hold cancels
    exporting    verified copy of new sessions onto the USB stick
    error        a short message and what to do; a mode hold acknowledges

The model (the controller) supplies `on_enter_<state>` callbacks, the `before` callbacks named
in the table and the condition `poses_complete`; each receives the transitions `EventData`.
The machine itself guarantees the LED safety step of DESIGN.md: before every
state change the ring is disarmed and forced low, after every event (`finalize_event`) it is
forced low again unless the state is one that may expose, and any exception raised by a
callback (`on_exception`) forces it low and moves to `error`.
"""

from __future__ import annotations

from typing import Any, Protocol

from transitions import EventData, Machine

STATES = ["starting", "idle", "capturing", "solving", "guiding", "calibrating", "gain_guide",
          "gain_capture", "locating", "exporting", "error"]
ARMED_STATES = frozenset({"capturing", "calibrating", "gain_capture"})

# trigger, source, dest[, conditions]: the whole behaviour of the appliance in one table.
TRANSITIONS: list[dict[str, Any]] = [
    {"trigger": "ready", "source": "starting", "dest": "idle"},
    {"trigger": "shutter", "source": "idle", "dest": "capturing"},
    {"trigger": "captured", "source": "capturing", "dest": "solving"},
    {"trigger": "solved", "source": "solving", "dest": "idle"},
    {"trigger": "mode_hold", "source": "solving", "dest": "idle", "before": "cancel_job"},
    {"trigger": "mode_hold", "source": "idle", "dest": "guiding",
     "before": "begin_calibration"},
    {"trigger": "shutter", "source": "guiding", "dest": "calibrating"},
    {"trigger": "mode_hold", "source": "guiding", "dest": "idle"},
    {"trigger": "pose_captured", "source": "calibrating", "dest": "gain_guide",
     "conditions": "poses_complete"},
    {"trigger": "pose_captured", "source": "calibrating", "dest": "guiding"},
    {"trigger": "shutter", "source": "gain_guide", "dest": "gain_capture"},
    {"trigger": "mode_hold", "source": "gain_guide", "dest": "locating", "before": "skip_gains"},
    {"trigger": "gains_captured", "source": "gain_capture", "dest": "locating"},
    {"trigger": "calibrated", "source": "locating", "dest": "idle"},
    {"trigger": "mode_hold", "source": "locating", "dest": "idle", "before": "cancel_job"},
    {"trigger": "stick_inserted", "source": "idle", "dest": "exporting"},
    {"trigger": "exported", "source": "exporting", "dest": "idle"},
    {"trigger": "fail", "source": "*", "dest": "error"},
    {"trigger": "mode_hold", "source": "error", "dest": "idle", "before": "acknowledge"},
]


class LedSafety(Protocol):
    """The part of the LED ring the machine needs (smartflash.rig.leds.LedRing)."""

    def disarm(self) -> None: ...

    def all_off(self) -> None: ...


def build_machine(model: Any, ring: LedSafety, on_error: Any, *, graph: bool = False) -> Machine:
    """Attach the appliance machine to `model`; `on_error(event_data)` handles exceptions.

    `graph=True` builds a GraphMachine (mermaid, no Graphviz needed) for the docs diagram.
    """
    def leds_safe(event: EventData) -> None:
        ring.disarm()

    def leds_check(event: EventData) -> None:
        if event.model.state not in ARMED_STATES:
            ring.disarm()

    def exception(event: EventData) -> None:
        ring.disarm()
        on_error(event)

    kwargs: dict[str, Any] = {
        "states": STATES, "transitions": TRANSITIONS, "initial": "starting",
        "auto_transitions": False, "ignore_invalid_triggers": False,
        "before_state_change": [leds_safe], "finalize_event": [leds_check],
        "on_exception": [exception], "model_attribute": "state", "send_event": True}
    if graph:
        from transitions.extensions import GraphMachine

        return GraphMachine(model, graph_engine="mermaid", title="Smart Flash appliance",
                            **kwargs)
    return Machine(model, **kwargs)


def mermaid_diagram() -> str:
    """The state diagram as mermaid text, for docs/state-machine.md."""
    class _Model:
        def poses_complete(self, event: EventData) -> bool:
            return False

        def cancel_job(self, event: EventData) -> None: ...

        def begin_calibration(self, event: EventData) -> None: ...

        def skip_gains(self, event: EventData) -> None: ...

        def acknowledge(self, event: EventData) -> None: ...

    class _Ring:
        def disarm(self) -> None: ...

        def all_off(self) -> None: ...

    model = _Model()
    build_machine(model, _Ring(), lambda event: None, graph=True)
    return model.get_graph().draw(None)
