"""ROS 1 Master API client (XML-RPC on ROS_MASTER_URI).

Every call returns ``[code, statusMessage, value]``; code 1 is success. :class:`MasterClient`
unwraps the value and raises :class:`MasterError` with the master's own message otherwise.
"""

from __future__ import annotations

from typing import Any

from drivers.intera_udp.errors import InteraError
from drivers.intera_udp.xmlrpc_http import call


class MasterError(InteraError):
    """The master refused a call or could not be reached; the message says which and why."""


class MasterClient:
    """Calls on the master for one node (``caller_id``)."""

    def __init__(self, master_uri: str, caller_id: str, timeout_s: float = 5.0) -> None:
        self.uri = master_uri if master_uri.endswith("/") else master_uri + "/"
        self.caller_id = caller_id
        self.timeout_s = timeout_s

    async def _call(self, method: str, *args: Any) -> Any:
        try:
            code, status, value = await call(self.uri, method, self.caller_id, *args, timeout_s=self.timeout_s)
        except (OSError, TimeoutError) as exc:
            raise MasterError(
                f"cannot reach the ROS master at {self.uri} ({exc}); check ROS_MASTER_URI and the network"
            ) from None
        except Exception as exc:  # xmlrpc Fault / ProtocolError / malformed reply
            raise MasterError(f"master {self.uri} {method} failed: {exc}") from None
        if code != 1:
            raise MasterError(f"master {self.uri} {method}: {status}")
        return value

    async def register_publisher(self, topic: str, topic_type: str, caller_api: str) -> list[str]:
        return await self._call("registerPublisher", topic, topic_type, caller_api)

    async def unregister_publisher(self, topic: str, caller_api: str) -> int:
        return await self._call("unregisterPublisher", topic, caller_api)

    async def register_subscriber(self, topic: str, topic_type: str, caller_api: str) -> list[str]:
        return await self._call("registerSubscriber", topic, topic_type, caller_api)

    async def unregister_subscriber(self, topic: str, caller_api: str) -> int:
        return await self._call("unregisterSubscriber", topic, caller_api)

    async def get_param(self, key: str) -> Any:
        return await self._call("getParam", key)

    async def lookup_node(self, name: str) -> str:
        return await self._call("lookupNode", name)

    async def get_system_state(self) -> list:
        return await self._call("getSystemState")
