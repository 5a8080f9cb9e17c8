"""Opening zenoh sessions with a safe default config.

Default: **client** mode connected to the router at ``tcp/127.0.0.1:7447``, multicast
scouting and gossip off, listening on nothing. (Peer mode with gossip off does not route
between peers through a router in zenoh 1.x, so client mode is the safe single-router
default.) Layers, later wins:

1. the defaults above (or, when ``config_file`` is given, that zenoh JSON5 file as the base);
2. fields of :class:`ZenohParams` set in a node's or launch file's config;
3. environment: ``MMPC_ZENOH_CONFIG`` (file), ``MMPC_ZENOH_MODE``, ``MMPC_ZENOH_CONNECT`` and
   ``MMPC_ZENOH_LISTEN`` (comma-separated endpoints);
4. command-line flags (``--connect``, ``--listen``, ``--zenoh-config``).
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, replace
from typing import Callable, Literal, Mapping, overload

import zenoh

from mmpc.errors import ConfigError

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
ENV_CONFIG, ENV_MODE, ENV_CONNECT, ENV_LISTEN = "MMPC_ZENOH_CONFIG", "MMPC_ZENOH_MODE", "MMPC_ZENOH_CONNECT", "MMPC_ZENOH_LISTEN"


@dataclass
class ZenohParams:
    """How a process joins the zenoh network. ``None`` means "not set": the default applies
    (or the value in ``config_file`` when one is given)."""

    mode: Literal["client", "peer", "router"] | None = None  # default client (router for `mmpc router`)
    connect: list[str] | None = None  # endpoints, default [tcp/127.0.0.1:7447] (none for a router)
    listen: list[str] | None = None  # endpoints, default [] (a router: [tcp/127.0.0.1:7447])
    config_file: str | None = None  # a zenoh JSON5 config used as the base
    open_timeout_s: float = 10.0  # keep trying to reach the router this long at start

    def with_env(self, env: Mapping[str, str] | None = None) -> "ZenohParams":
        """These params with the MMPC_ZENOH_* environment variables applied on top."""
        values: Mapping[str, str] = os.environ if env is None else env
        out = replace(self)
        if values.get(ENV_CONFIG):
            out.config_file = values[ENV_CONFIG]
        if values.get(ENV_MODE):
            mode = values[ENV_MODE].strip()
            if mode not in ("client", "peer", "router"):
                raise ConfigError(f"{ENV_MODE}='{mode}': expected one of 'client', 'peer', 'router'")
            out.mode = mode  # type: ignore[assignment]
        if values.get(ENV_CONNECT):
            out.connect = _endpoints(values[ENV_CONNECT])
        if ENV_LISTEN in values:
            out.listen = _endpoints(values[ENV_LISTEN])
        return out


def _endpoints(text: str) -> list[str]:
    return [e.strip() for e in text.split(",") if e.strip()]


def zenoh_config(params: ZenohParams, *, default_mode: str = "client") -> zenoh.Config:
    """The zenoh Config for ``params`` (no environment applied: see :meth:`ZenohParams.with_env`)."""
    if params.config_file:
        try:
            conf = zenoh.Config.from_file(params.config_file)
        except Exception as exc:
            raise ConfigError(f"{params.config_file}: invalid zenoh config: {_first_line(exc)}") from None
        mode: str | None = params.mode
    else:
        conf = zenoh.Config()
        mode = params.mode or default_mode
        _insert(conf, "scouting/multicast/enabled", False)
        _insert(conf, "scouting/gossip/enabled", False)
        _insert(conf, "scouting/delay", 0)  # a router otherwise waits 500 ms before it serves
        if params.connect is None:
            params = replace(params, connect=[] if mode == "router" else [DEFAULT_ROUTER_ENDPOINT])
        if params.listen is None:
            params = replace(params, listen=[DEFAULT_ROUTER_ENDPOINT] if mode == "router" else [])
    if mode is not None:
        _insert(conf, "mode", mode)
    if params.connect is not None:
        _insert(conf, "connect/endpoints", params.connect)
    if params.listen is not None:
        _insert(conf, "listen/endpoints", params.listen)
    return conf


def _insert(conf: zenoh.Config, key: str, value) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except Exception as exc:
        raise ConfigError(f"zenoh config '{key}' = {value!r}: {_first_line(exc)}") from None


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


@overload
def open_session(params: ZenohParams, *, default_mode: str = "client") -> zenoh.Session: ...


@overload
def open_session(params: ZenohParams, *, default_mode: str = "client",
                 should_stop: Callable[[], bool]) -> zenoh.Session | None: ...


def open_session(params: ZenohParams, *, default_mode: str = "client",
                 should_stop: Callable[[], bool] = lambda: False) -> zenoh.Session | None:
    """Open a session, retrying for ``params.open_timeout_s`` while the router is not reachable.

    Returns None if ``should_stop()`` became true while waiting (never without ``should_stop``); raises ConnectionError
    (one line, naming the endpoints) when the time is up.
    """
    conf_params = params
    deadline = time.monotonic() + max(0.0, params.open_timeout_s)
    while True:
        try:
            return zenoh.open(zenoh_config(conf_params, default_mode=default_mode))
        except ConfigError:
            raise
        except Exception as exc:
            if should_stop():
                return None
            if time.monotonic() >= deadline:
                where = ", ".join(params.connect or [DEFAULT_ROUTER_ENDPOINT])
                raise ConnectionError(f"cannot open a zenoh session to {where} within "
                                      f"{params.open_timeout_s:g} s: {_first_line(exc)}") from None
            time.sleep(0.05)


def session_params_from_args(base: ZenohParams, *, connect: list[str] | None = None,
                             listen: list[str] | None = None, config_file: str | None = None) -> ZenohParams:
    """``base`` with the environment, then command-line values, applied."""
    out = base.with_env()
    if config_file:
        out.config_file = config_file
    if connect:
        out.connect = list(connect)
    if listen is not None:
        out.listen = list(listen)
    return out


__all__ = ["ZenohParams", "zenoh_config", "open_session", "session_params_from_args", "DEFAULT_ROUTER_ENDPOINT"]
