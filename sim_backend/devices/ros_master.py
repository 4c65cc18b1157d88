"""An emulated ROS 1 master: the Master API and the parameter server over XML-RPC.

Enough of rosmaster for a Sawyer graph and for the real ROS tools (rostopic, rospy, roscpp):
register/unregister publishers, subscribers and services, publisherUpdate to subscribers when the
publisher list changes, lookupNode, getSystemState, getPublishedTopics, getTopicTypes, getUri,
getPid, and the parameter server with namespaces (getParam of a namespace returns a dict). A node
that registers a name already taken by another URI replaces it, and the old one is told to shut
down, as rosmaster does.
"""

from __future__ import annotations

import asyncio
import logging
import os
from typing import Any

from drivers.intera_udp.xmlrpc_http import XmlRpcServer, call

log = logging.getLogger(__name__)


def _ok(value: Any, msg: str = "") -> list:
    return [1, msg, value]


class EmulatedRosMaster:
    """``await start()``; the URI is :attr:`uri` (port 0 picks a free one)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 11311, params: dict[str, Any] | None = None) -> None:
        self.nodes: dict[str, str] = {}  # caller_id → slave API URI
        self.publishers: dict[str, list[str]] = {}  # topic → caller_ids
        self.subscribers: dict[str, list[str]] = {}
        self.topic_types: dict[str, str] = {}
        self.services: dict[str, tuple[str, str]] = {}
        self.params: dict[str, Any] = {}
        for key, value in (params or {}).items():
            self._set(key, value)
        self._server = XmlRpcServer(self._api(), host, port)
        self._tasks: set[asyncio.Task] = set()

    @property
    def uri(self) -> str:
        return self._server.uri

    @property
    def bad_requests(self) -> int:
        return self._server.bad_requests

    async def start(self) -> None:
        await self._server.start()

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        await self._server.close()

    async def __aenter__(self) -> EmulatedRosMaster:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # --- registrations ---------------------------------------------------------------------------

    def _node(self, caller_id: str, api: str) -> None:
        old = self.nodes.get(caller_id)
        self.nodes[caller_id] = api
        if old is not None and old != api:
            self._spawn(call(old, "shutdown", "/master", f"new node registered with same name [{caller_id}]"))

    def _spawn(self, coro) -> None:
        task = asyncio.create_task(self._quiet(coro))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    @staticmethod
    async def _quiet(coro) -> None:
        try:
            await coro
        except Exception as exc:  # a dead node must not trouble the master
            log.debug("master notification failed: %s", exc)

    def _pub_uris(self, topic: str) -> list[str]:
        return [self.nodes[c] for c in self.publishers.get(topic, []) if c in self.nodes]

    def _notify(self, topic: str) -> None:
        uris = self._pub_uris(topic)
        for sub in self.subscribers.get(topic, []):
            if sub in self.nodes:
                self._spawn(call(self.nodes[sub], "publisherUpdate", "/master", topic, uris))

    def register_publisher(self, caller_id: str, topic: str, topic_type: str, caller_api: str) -> list:
        self._node(caller_id, caller_api)
        pubs = self.publishers.setdefault(topic, [])
        if caller_id not in pubs:
            pubs.append(caller_id)
        if topic_type != "*" or topic not in self.topic_types:
            self.topic_types[topic] = topic_type
        self._notify(topic)
        return _ok([self.nodes[s] for s in self.subscribers.get(topic, []) if s in self.nodes], f"Registered [{caller_id}] as publisher of [{topic}]")

    def unregister_publisher(self, caller_id: str, topic: str, caller_api: str) -> list:
        pubs = self.publishers.get(topic, [])
        if caller_id in pubs and self.nodes.get(caller_id) == caller_api:
            pubs.remove(caller_id)
            self._notify(topic)
            return _ok(1)
        return _ok(0)

    def register_subscriber(self, caller_id: str, topic: str, topic_type: str, caller_api: str) -> list:
        self._node(caller_id, caller_api)
        subs = self.subscribers.setdefault(topic, [])
        if caller_id not in subs:
            subs.append(caller_id)
        if topic not in self.topic_types and topic_type != "*":
            self.topic_types[topic] = topic_type
        return _ok(self._pub_uris(topic), f"Subscribed to [{topic}]")

    def unregister_subscriber(self, caller_id: str, topic: str, caller_api: str) -> list:
        subs = self.subscribers.get(topic, [])
        if caller_id in subs:
            subs.remove(caller_id)
            return _ok(1)
        return _ok(0)

    def register_service(self, caller_id: str, service: str, service_api: str, caller_api: str) -> list:
        self._node(caller_id, caller_api)
        self.services[service] = (caller_id, service_api)
        return _ok(1)

    def unregister_service(self, caller_id: str, service: str, service_api: str) -> list:
        return _ok(1 if self.services.pop(service, None) else 0)

    def lookup_service(self, caller_id: str, service: str) -> list:
        if service not in self.services:
            return [-1, f"no provider for [{service}]", ""]
        return _ok(self.services[service][1])

    def lookup_node(self, caller_id: str, node: str) -> list:
        if node not in self.nodes:
            return [-1, f"unknown node [{node}]", ""]
        return _ok(self.nodes[node])

    def system_state(self, caller_id: str) -> list:
        pubs = [[t, list(c)] for t, c in self.publishers.items() if c]
        subs = [[t, list(c)] for t, c in self.subscribers.items() if c]
        srvs = [[s, [c]] for s, (c, _) in self.services.items()]
        return _ok([pubs, subs, srvs])

    def published_topics(self, caller_id: str, subgraph: str = "") -> list:
        return _ok([[t, self.topic_types.get(t, "*")] for t, c in self.publishers.items() if c and t.startswith(subgraph)])

    def topic_types_list(self, caller_id: str) -> list:
        return _ok([[t, ty] for t, ty in self.topic_types.items()])

    # --- parameters ---------------------------------------------------------------------------------

    @staticmethod
    def _split(key: str) -> list[str]:
        return [p for p in key.strip("/").split("/") if p]

    def _set(self, key: str, value: Any) -> None:
        parts = self._split(key)
        node = self.params
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                node[p] = {}
            node = node[p]
        if parts:
            node[parts[-1]] = value

    def _get(self, key: str) -> tuple[bool, Any]:
        node: Any = self.params
        for p in self._split(key):
            if not isinstance(node, dict) or p not in node:
                return False, None
            node = node[p]
        return True, node

    def get_param(self, caller_id: str, key: str) -> list:
        found, value = self._get(key)
        return _ok(value) if found else [-1, f"Parameter [{key}] is not set", 0]

    def set_param(self, caller_id: str, key: str, value: Any) -> list:
        self._set(key, value)
        return _ok(0)

    def has_param(self, caller_id: str, key: str) -> list:
        return _ok(self._get(key)[0])

    def delete_param(self, caller_id: str, key: str) -> list:
        parts = self._split(key)
        found, parent = self._get("/".join(parts[:-1]))
        if found and isinstance(parent, dict) and parts and parts[-1] in parent:
            del parent[parts[-1]]
            return _ok(0)
        return [-1, f"Parameter [{key}] is not set", 0]

    def search_param(self, caller_id: str, key: str) -> list:
        ns = self._split(caller_id)[:-1]
        name = key.strip("/")
        while True:
            candidate = "/" + "/".join(ns + [name])
            if self._get(candidate)[0]:
                return _ok(candidate)
            if not ns:
                return [-1, f"Cannot find parameter [{key}] in an upwards search", ""]
            ns = ns[:-1]

    def param_names(self, caller_id: str) -> list:
        names: list[str] = []

        def walk(prefix: str, node: Any) -> None:
            if isinstance(node, dict) and node:
                for k, v in node.items():
                    walk(f"{prefix}/{k}", v)
            else:
                names.append(prefix)

        for k, v in self.params.items():
            walk(f"/{k}", v)
        return _ok(names)

    def _api(self) -> dict:
        return {
            "registerPublisher": self.register_publisher,
            "unregisterPublisher": self.unregister_publisher,
            "registerSubscriber": self.register_subscriber,
            "unregisterSubscriber": self.unregister_subscriber,
            "registerService": self.register_service,
            "unregisterService": self.unregister_service,
            "lookupService": self.lookup_service,
            "lookupNode": self.lookup_node,
            "getSystemState": self.system_state,
            "getPublishedTopics": self.published_topics,
            "getTopicTypes": self.topic_types_list,
            "getUri": lambda caller_id: _ok(self.uri),
            "getPid": lambda caller_id: _ok(os.getpid()),
            "getParam": self.get_param,
            "setParam": self.set_param,
            "hasParam": self.has_param,
            "deleteParam": self.delete_param,
            "searchParam": self.search_param,
            "subscribeParam": lambda caller_id, api, key: _ok(self._get(key)[1] if self._get(key)[0] else {}),
            "unsubscribeParam": lambda caller_id, api, key: _ok(1),
            "getParamNames": self.param_names,
        }
