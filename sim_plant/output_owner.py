"""One owner of the soft-PLC's outputs at a time: a connection that keeps its heartbeat moving.

A PLC that protects its drive takes its drive's commands from one master. The soft-PLC's
rule, the same over Modbus TCP (the owner is a TCP connection) and OPC UA (a session):

- **Handshake.** While nobody owns the outputs, the first output write that *changes the
  heartbeat* (the written heartbeat differs from the one the outputs hold) claims them for
  the writer's connection. Any other output write while nobody owns them is refused: a
  client that does not beat cannot drive, and the outputs keep their safe values.
- **Ownership.** While an owner holds them, output writes from every other connection are
  refused; reading stays open to everyone, as an HMI's does.
- **Loss.** The owner loses them when the PLC scan has seen its heartbeat unchanged for the
  watchdog time (``PlcLogic.heartbeat_stale``, the watchdog's own count) or when its
  connection closes. The outputs then go safe at once (``ProcessImage.go_safe``: run, fault
  reset off and setpoint 0 on every axis, in the image and in what the servers serve), and
  the loss latches the PLC's watchdog trip as a silent heartbeat does, so a new owner's
  fault-reset edge is needed before its run reaches a drive.

Which connection may become owner at all is the transport's business (an OPC UA security
policy admits the gateway's user only); this class keeps the one owner and counts refusals
in ``OutputAccess`` for the operator API.
"""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel, ConfigDict


class OutputAccess(BaseModel):
    """Who owns the outputs, and who tried to write them without being allowed."""

    model_config = ConfigDict(extra="forbid")

    owner: str | None = None  # the owner's peer (Modbus host:port, OPC UA session)
    refused_writes: int = 0  # output writes refused by the rule above
    last_refused_writer: str | None = None  # peer of the latest refused write


class Refusal(StrEnum):
    """Why an output write was refused (the servers' log lines say this)."""

    OWNED = "another connection owns the outputs"
    NO_HANDSHAKE = "nobody owns the outputs and the write does not change the heartbeat"
    NOT_PERMITTED = "this user may not own the outputs"


class OutputOwnership:
    """The outputs' one owner (any object standing for a connection or session)."""

    def __init__(self, access: OutputAccess) -> None:
        self._access = access
        self._owner: object | None = None
        self.losses = 0  # owners lost (gone or silent): the PLC latches a trip for each

    @property
    def owner(self) -> object | None:
        return self._owner

    def owns(self, writer: object) -> bool:
        return writer is self._owner

    def admit(self, writer: object, peer: str, beats: bool) -> Refusal | None:
        """Whether ``writer`` (shown as ``peer``) may write the outputs now; ``beats``: the
        write changes the heartbeat, which claims the outputs while nobody owns them."""
        if self._owner is None and beats:
            self._owner = writer
            self._access.owner = peer
        if self._owner is writer:
            return None
        return self.refuse(peer, Refusal.OWNED if self._owner is not None else Refusal.NO_HANDSHAKE)

    def refuse(self, peer: str, refusal: Refusal) -> Refusal:
        """Count a refused write from ``peer``."""
        self._access.refused_writes += 1
        self._access.last_refused_writer = peer
        return refusal

    def release(self, writer: object) -> bool:
        """``writer``'s connection has closed; True if it owned the outputs (now lost)."""
        return writer is self._owner and self._lose()

    def expire(self) -> bool:
        """The owner's heartbeat went stale; True if there was an owner (now lost)."""
        return self._owner is not None and self._lose()

    def _lose(self) -> bool:
        self._owner = None
        self._access.owner = None
        self.losses += 1
        return True
