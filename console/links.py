"""The operator side's network links (the console's only aiomqtt and httpx user): publish plans.

Over MQTT a plan goes to ``gridcourier/<robot>/plan``, retained with QoS 1, so a robot that
connects later still gets it. To a jsonblob-style server it is POSTed to the collection URL
(``.../api/jsonBlob``: the answer's ``Location`` is the blob URL) or PUT to a blob URL.
"""

from __future__ import annotations

import logging
import ssl

import aiomqtt
import httpx

from gridcourier.errors import GridcourierError
from gridcourier.mqtt_url import BrokerAddress
from gridcourier.protocol import Plan, topic

log = logging.getLogger(__name__)


class PublishError(GridcourierError, ConnectionError):
    """A plan could not be published; the message says where and why."""


async def publish_mqtt(plan: Plan, url: str, robot_id: str, *, timeout_s: float = 5.0) -> None:
    """Publish ``plan`` as the robot's retained plan."""
    address = BrokerAddress.parse(url)
    tls = ssl.create_default_context() if address.tls else None
    try:
        async with aiomqtt.Client(address.host, address.port, username=address.username,
                                  password=address.password, tls_context=tls, timeout=timeout_s,
                                  logger=log) as client:
            await client.publish(topic(robot_id, "plan"), plan.to_json(), qos=1, retain=True,
                                 timeout=timeout_s)
    except aiomqtt.MqttError as exc:
        raise PublishError(f"cannot publish to {address}: {exc}") from exc
    log.info("plan %s published to %s for %s", plan.plan_id, address, robot_id)


async def publish_blob(plan: Plan, url: str, *, token: str | None = None,
                       timeout_s: float = 10.0) -> str:
    """POST (to a collection URL) or PUT (to a blob URL) ``plan``; return the blob's URL."""
    headers = {"Content-Type": "application/json", "Accept": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    collection = url.rstrip("/").endswith("/api/jsonBlob")
    try:
        async with httpx.AsyncClient(follow_redirects=True, timeout=timeout_s) as http:
            if collection:
                response = await http.post(url, content=plan.to_json(), headers=headers)
            else:
                response = await http.put(url, content=plan.to_json(), headers=headers)
    except httpx.HTTPError as exc:
        raise PublishError(f"cannot reach {url}: {exc or type(exc).__name__}") from exc
    expected = 201 if collection else 200
    if response.status_code != expected:
        detail = response.text[:120].strip().replace("\n", " ")
        raise PublishError(f"{url} answered HTTP {response.status_code}: {detail}")
    location = response.headers.get("Location", url) if collection else url
    log.info("plan %s published to %s", plan.plan_id, location)
    return location
