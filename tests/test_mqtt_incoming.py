"""The one way messages come in (:class:`gridcourier.mqtt.Incoming`), on a real mosquitto."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from mosquitto import Broker
from waiting import until

from gridcourier.mqtt import Incoming, MqttError, connection, publish, subscribe
from gridcourier.mqtt_url import Brokers

pytestmark = pytest.mark.timeout(60)


async def test_a_flood_comes_in_whole_and_in_order(tmp_path: Path) -> None:
    broker = Broker(tmp_path, persistent=False)
    broker.start()
    try:
        address = Brokers.parse(broker.url)
        async with connection(address) as listener, connection(address) as sender:
            await subscribe(listener, "flood/#", qos=1)
            # sent before anything is taken: the listener's socket and queue hold them, read in bursts
            for k in range(600):
                await publish(sender, f"flood/{k % 7}", str(k), qos=1)
            got: list[int] = []
            async for message in Incoming(listener):
                assert isinstance(message.payload, bytes)
                got.append(int(message.payload))
                if len(got) == 600:
                    break
            assert got == list(range(600))
    finally:
        broker.stop()


async def test_a_lost_connection_ends_the_messages_once_those_in_are_taken(tmp_path: Path) -> None:
    broker = Broker(tmp_path, persistent=False)
    broker.start()
    address = Brokers.parse(broker.url)
    asserted = False
    try:
        async with connection(address) as listener:
            await subscribe(listener, "last/words", qos=1)
            async with connection(address) as sender:
                for k in range(5):
                    await publish(sender, "last/words", str(k), qos=1)
            await until(lambda: len(listener.messages) == 5, 10, "five messages queued")
            messages = Incoming(listener)
            broker.kill()
            got = [int(m.payload) for m in [await messages.__anext__() for _ in range(5)]
                   if isinstance(m.payload, bytes)]
            assert got == [0, 1, 2, 3, 4]
            with pytest.raises(MqttError, match="Disconnected"):
                await asyncio.wait_for(messages.__anext__(), 10)
            with pytest.raises(MqttError):  # and again, at once, for whoever asks next
                await asyncio.wait_for(messages.__anext__(), 1)
            with pytest.raises(MqttError):  # a reader that begins after the loss
                await asyncio.wait_for(Incoming(listener).__anext__(), 10)
            asserted = True
    except MqttError:
        if not asserted:  # leaving the block on a dead broker may raise, and only that
            raise
    finally:
        broker.stop()
