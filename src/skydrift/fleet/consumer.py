"""Reading the fleet's warnings: a durable, acknowledged JetStream consumer.

``read_warnings`` binds (or creates) the durable pull consumer ``durable`` on the
warnings stream and hands each warning (a dict) to ``on_warning``; the message is
acknowledged only after ``on_warning`` returned, so a reader that stops or crashes
and starts again under the same durable name gets every warning it had not finished
— a warning is never lost between the broker and its consumer (one that was being
handled when the reader died is delivered again ``ACK_WAIT_S`` after it was first sent).
With ``follow`` it keeps waiting for new warnings; without, it ends when the consumer has
nothing pending: no new warning and none delivered but unacknowledged.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Callable

import nats.errors
import nats.js.errors
from nats.js import api

from . import subjects as S
from .broker import BrokerError, connect, ensure_streams

log = logging.getLogger(__name__)

DEFAULT_DURABLE = "skydrift-warnings"
DEFAULT_EVENTS_DURABLE = "skydrift-events"
"""``--events``' own default durable: one consumer cannot read both subjects."""
ACK_WAIT_S = 5.0
"""A delivered warning not acknowledged within this time (s) is delivered again."""


async def _check_durable(js, durable: str, subject: str) -> None:
    """Refuse a durable consumer that already reads the other subject: binding it would print the
    warnings as events (or the reverse) and acknowledge them for the other reader (``BrokerError``)."""
    try:
        info = await js.consumer_info(S.WARNINGS_STREAM, durable)
    except nats.js.errors.NotFoundError:
        return
    existing = getattr(info.config, "filter_subject", None)
    if existing and existing != subject:
        what = "events" if existing.startswith(S.EVENTS_PREFIX) else "warnings"
        raise BrokerError(f"the durable consumer {durable!r} reads the fleet's {what} ({existing}), not {subject}: "
                          f"give this reader another --durable name")


async def read_warnings(url: str, on_warning: Callable[[dict], None], *, durable: str | None = None,
                        follow: bool = False, events: bool = False, stop: asyncio.Event | None = None,
                        idle_s: float = 1.0, batch: int = 256) -> int:
    """Deliver the warnings (``events``: the events) not yet acknowledged by ``durable`` (None: the
    default of each, ``DEFAULT_DURABLE`` / ``DEFAULT_EVENTS_DURABLE``); returns how many were delivered."""
    if durable is None:
        durable = DEFAULT_EVENTS_DURABLE if events else DEFAULT_DURABLE
    nc = await connect(url, name=f"skydrift-warnings-{durable}")
    js = nc.jetstream()
    n = 0
    try:
        await ensure_streams(js)
        subject = f"{S.EVENTS_PREFIX}.>" if events else f"{S.WARNINGS_PREFIX}.>"
        await _check_durable(js, durable, subject)
        cfg = api.ConsumerConfig(durable_name=durable, ack_policy=api.AckPolicy.EXPLICIT, ack_wait=ACK_WAIT_S,
                                 deliver_policy=api.DeliverPolicy.ALL, filter_subject=subject, max_ack_pending=10_000)
        psub = await js.pull_subscribe(subject, durable=durable, stream=S.WARNINGS_STREAM, config=cfg)
        while stop is None or not stop.is_set():
            try:
                msgs = await psub.fetch(batch, timeout=idle_s)
            except (nats.errors.TimeoutError, asyncio.TimeoutError):
                if not follow:
                    info = await psub.consumer_info()
                    if not info.num_pending and not info.num_ack_pending:
                        break
                continue
            except nats.errors.Error as exc:  # e.g. the broker restarting: the client reconnects
                log.warning("warnings: %s; retrying", exc)
                await asyncio.sleep(0.5)
                continue
            for m in msgs:
                try:
                    d = json.loads(m.data)
                except ValueError:
                    log.warning("warnings: a message on %s is not JSON; acknowledged and skipped", m.subject)
                    await m.ack()
                    continue
                on_warning(d)
                n += 1
                await m.ack_sync()  # acknowledged by the broker before the next one: a crash re-delivers at most this one
    finally:
        await nc.close()
    return n
