"""A small REST API for the operator: buttons, e-stop, hoist, payload, fault injection, state.

People (curl, a browser at ``/docs``) and tests use it to play the operator while
`crane-sim` runs; the commands are those of scenario files (`sim_plant.commands`), so
``POST /api/v1/operator {"do": "press_forward"}`` means what the same scenario entry means
(``{"do": "press_forward", "axis": "bridge"}``, or ``press_<axis>_forward``: `sim_plant.commands`).
``PUT /api/v1/payload {"id": 1}`` is the payload change as a resource: 200 when payload 1
hangs on the hook on return, 202 when the change waits for the crane to come to rest (the
state's ``payload_waiting_for`` says what for), 422 when the crane has no such payload.
It runs in the simulator's event loop and calls the SoftPlc directly, between ticks.

There is no authentication: `crane-sim` binds it to 127.0.0.1 unless told otherwise, and
it is a test rig's panel, not a plant interface.
"""

from __future__ import annotations

from fastapi import FastAPI, HTTPException, Response, status

from sim_plant.commands import Command, OperatorRequest, PayloadCommand, PayloadSelection
from sim_plant.softplc import SimState, SoftPlc


def create_app(sim: SoftPlc) -> FastAPI:
    app = FastAPI(title="crane-sim operator", version="1")

    def carry_out(command: Command) -> None:
        try:
            sim.apply(command)
        except ValueError as error:
            raise HTTPException(status_code=422, detail=str(error)) from None

    @app.get("/api/v1/state")
    async def state() -> SimState:
        return sim.snapshot()

    @app.post("/api/v1/operator")
    async def operate(command: OperatorRequest) -> SimState:
        carry_out(command.root)
        return sim.snapshot()

    @app.put(
        "/api/v1/payload",
        responses={status.HTTP_202_ACCEPTED: {"description": "waits for the crane to rest"}},
    )
    async def change_payload(selection: PayloadSelection, response: Response) -> SimState:
        carry_out(PayloadCommand(do="change_payload", id=selection.id))
        if sim.rigging.pending is not None:
            response.status_code = status.HTTP_202_ACCEPTED
        return sim.snapshot()

    return app
