"""The appliance's state machine (pytransitions), built from the states in `states.py`.

Every state object there names its transitions; this module turns them into one table and
adds the global edges (`fail` to `error`, `battery_critical` to `powering_off`). The model
(the controller) gets `entered(state)` on
every entry. The machine itself guarantees the LED safety step of DESIGN.md: before every
state change the ring is disarmed and forced low, after every event (`finalize_event`) it is
forced low again unless the state is one that may expose, and any exception raised by a
callback (`on_exception`) forces it low and moves to `error`.
"""

from __future__ import annotations

from typing import Any, Protocol

from transitions import EventData, Machine

from smartflash.appliance.messages import busy_hint
from smartflash.appliance.states import ALL_STATES, BY_NAME, GLOBAL_EDGES, Go

STATES = [state.name for state in ALL_STATES]
ARMED_STATES = frozenset(state.name for state in ALL_STATES if state.armed)


def _edge(source: str, go: Go) -> dict[str, Any]:
    """One transitions table row for `go`; callbacks receive the controller."""
    row: dict[str, Any] = {"trigger": go.trigger, "source": source, "dest": go.dest}
    if go.before is not None:
        row["before"] = lambda event, f=go.before: f(event.model)
    if go.condition is not None:
        row["conditions"] = lambda event, f=go.condition: f(event.model)
    return row


TRANSITIONS: list[dict[str, Any]] = [
    *(_edge(state.name, go) for state in ALL_STATES for go in state.transitions),
    *(_edge("*", go) for go in GLOBAL_EDGES),
]


class LedSafety(Protocol):
    """The part of the LED ring the machine needs (smartflash.rig.leds.LedRing)."""

    def disarm(self) -> None: ...

    def all_off(self) -> None: ...


def build_machine(model: Any, ring: LedSafety, on_error: Any, *, graph: bool = False) -> Machine:
    """Attach the appliance machine to `model`; `on_error(event_data)` handles exceptions.

    `model.entered(state)` is called on entering each state. `graph=True` builds a
    GraphMachine (mermaid, no Graphviz needed) for the docs diagram.
    """
    def leds_safe(event: EventData) -> None:
        ring.disarm()

    def leds_check(event: EventData) -> None:
        if event.model.state not in ARMED_STATES:
            ring.disarm()

    def exception(event: EventData) -> None:
        ring.disarm()
        on_error(event)

    def entered(event: EventData) -> None:
        event.model.entered(BY_NAME[event.model.state])

    states = [{"name": name, "on_enter": [entered]} for name in STATES]
    kwargs: dict[str, Any] = {
        "states": states, "transitions": TRANSITIONS, "initial": "starting",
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
    class _Ring:
        def disarm(self) -> None: ...

        def all_off(self) -> None: ...

    model = type("Model", (), {})()
    build_machine(model, _Ring(), lambda event: None, graph=True)
    return model.get_graph().draw(None)


def states_table() -> str:
    """The states as a markdown table for docs/state-machine.md: what happens, what the OLED
    shows, whether the LED ring is armed and what a refused press shows."""
    rows = ["| state | what happens | the OLED shows | LED ring | a refused press shows |",
            "|---|---|---|---|---|"]
    for state in ALL_STATES:
        rows.append(f"| {state.name} | {state.doc} | {state.shows} "
                    f"| {'armed' if state.armed else 'off'} "
                    f"| {state.hint or busy_hint(state.name)} |")
    return "\n".join(rows)


GENERATED = {"states": states_table, "diagram": lambda: f"```mermaid\n{mermaid_diagram()}\n```"}


def with_generated_sections(doc: str) -> str:
    """`doc` with each `<!-- generated: NAME -->` ... `<!-- end: NAME -->` block redrawn from
    the state objects (docs/state-machine.md; a test checks that the file is current)."""
    for name, draw in GENERATED.items():
        start, end = f"<!-- generated: {name} -->", f"<!-- end: {name} -->"
        head, found, rest = doc.partition(start)
        if not found:
            raise ValueError(f"no {start} marker")
        _, found, tail = rest.partition(end)
        if not found:
            raise ValueError(f"no {end} marker")
        doc = f"{head}{start}\n{draw().strip()}\n{end}{tail}"
    return doc


if __name__ == "__main__":  # python -m smartflash.appliance.machine docs/state-machine.md
    import sys
    from pathlib import Path

    target = Path(sys.argv[1])
    target.write_text(with_generated_sections(target.read_text(encoding="utf-8")),
                      encoding="utf-8")
