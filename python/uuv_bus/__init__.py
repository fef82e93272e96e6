"""Read the bus of a running UUV process set from Python, with the `iceoryx2` package.

A run of `uuv-supervisor` has its own iceoryx2 identity: a run id (the file prefix of every
shared-memory object is ``uuv<run id>_``) and a root path. The supervisor prints both on its
first line (``run <id> folder <dir> ipc root <root> prefix <prefix>``) and hands them to its
children as ``UUV_RUN_ID`` and ``UUV_IPC_ROOT``; :func:`join_run` configures a Python iceoryx2
node the same way (``shared_types::ipc::RunIpc::new`` on the Rust side), and
:meth:`Run.subscribe` opens one topic's publish-subscribe and event services (created by the
supervisor; a Python peer only opens them) with a subscriber and a listener that wakes it.

The message layouts (:mod:`uuv_bus.layouts`) are generated from the Rust ``repr(C)`` types
and checked again on import; iceoryx2 itself refuses to open a service whose type name, size
or alignment differ. The peer is read-only: it never publishes on the run's topics.

    import uuv_bus
    run = uuv_bus.join_run()                   # from UUV_RUN_ID / UUV_IPC_ROOT
    sonar = run.subscribe("uuv/sonar_frame")
    for frame in sonar.messages(timeout_s=5.0):
        print(frame.cycle, min(frame.ranges_m))
"""

from __future__ import annotations

import ctypes
import os
import time
from dataclasses import dataclass
from typing import Iterator, Optional

import iceoryx2 as iox2

from .layouts import TOPICS  # noqa: F401  (re-exported)
from .layouts import *  # noqa: F401,F403

ENV_RUN_ID = "UUV_RUN_ID"
ENV_IPC_ROOT = "UUV_IPC_ROOT"
#: Event id a publisher of the run notifies after each sample (shared_types::ipc::EVENT_SAMPLE).
EVENT_SAMPLE = 1
#: Largest subscriber queue a service of the run allows (ipc::MAX_SUBSCRIBER_BUFFER).
MAX_SUBSCRIBER_BUFFER = 1024


class BusError(RuntimeError):
    """Joining a run or opening a topic failed; the message names what and where."""


def default_root_base() -> str:
    """Where runs live when no root is given (shared_types::ipc::default_root_base)."""
    systemd = os.environ.get("RUNTIME_DIRECTORY", "")
    first = systemd.split(":")[0] if systemd else ""
    if first.startswith("/"):
        return first
    xdg = os.environ.get("XDG_RUNTIME_DIR", "")
    if xdg.startswith("/"):
        return os.path.join(xdg, "uuv")
    return f"/tmp/uuv-iox2-{os.geteuid()}"


def parse_run_line(line: str) -> tuple[str, str]:
    """(run id, ipc root) from the supervisor's ``run <id> ... ipc root <root> prefix ...`` line."""
    words = line.split()
    try:
        if words[0] != "run":
            raise ValueError
        run_id = words[1]
        root = line.split(" ipc root ", 1)[1].rsplit(" prefix ", 1)[0]
    except (IndexError, ValueError):
        raise BusError(f"not a supervisor run line: {line!r}") from None
    return run_id, root


@dataclass
class Run:
    """A Python iceoryx2 node inside one run."""

    run_id: str
    root: str
    node: "iox2.Node"

    @property
    def prefix(self) -> str:
        """The file prefix of the run's shared-memory objects."""
        return f"uuv{self.run_id}_"

    def subscribe(
        self, service: str, buffer: int = 64, open_timeout_s: float = 10.0
    ) -> "Topic":
        """Subscribes to a data topic (``uuv/sonar_frame``, ``uuv/vehicle_state``, ...).

        Retries opening for ``open_timeout_s``, as the run's own services do: the supervisor
        creates the services before it starts its children, a peer started together with it
        may come first.
        """
        if service not in TOPICS:
            raise BusError(f"unknown topic {service!r}; topics: {', '.join(TOPICS)}")
        msg = TOPICS[service]
        name = iox2.ServiceName.new(service)
        deadline = time.monotonic() + open_timeout_s
        while True:
            try:
                pubsub = self.node.service_builder(name).publish_subscribe(msg).open()
                event = self.node.service_builder(name).event().open()
                break
            except Exception as e:  # iceoryx2's open errors
                if time.monotonic() >= deadline:
                    raise BusError(
                        f"cannot open {service} ({msg.type_name()}) in run {self.run_id} "
                        f"under {self.root}: {e}"
                    ) from e
                time.sleep(0.02)
        size = max(1, min(buffer, MAX_SUBSCRIBER_BUFFER))
        try:
            sub = pubsub.subscriber_builder().buffer_size(size).create()
            listener = event.listener_builder().create()
        except Exception as e:
            raise BusError(f"cannot create a subscriber on {service}: {e}") from e
        return Topic(service, msg, sub, listener)


@dataclass
class Topic:
    """A subscriber on one topic, woken by the topic's event service."""

    service: str
    msg: type
    subscriber: "iox2.Subscriber"
    listener: "iox2.Listener"

    def try_receive(self) -> Optional[ctypes.Structure]:
        """The next queued message (a copy out of shared memory), or None."""
        sample = self.subscriber.receive()
        if sample is None:
            return None
        value = self.msg.from_buffer_copy(sample.payload().contents)
        sample.delete()
        return value

    def messages(self, timeout_s: float = 5.0) -> Iterator[ctypes.Structure]:
        """Messages as they come; stops after ``timeout_s`` without one (the run ended)."""
        while True:
            got = False
            while (m := self.try_receive()) is not None:
                got = True
                yield m
            if got:
                continue
            # sleep until a publisher notifies (no busy poll); wake-ups of other event ids
            # (a dead notifier) just lead to another look at the queue
            events = self.listener.timed_wait(iox2.Duration.from_secs_f64(timeout_s))
            if not events and not self.subscriber.has_samples():
                return


def to_dict(m: ctypes.Structure) -> dict:
    """A message as a dict of its fields (nested structs as dicts, arrays as lists), padding
    fields (``_pad``) left out."""

    def val(v):
        if isinstance(v, ctypes.Structure):
            return to_dict(v)
        if isinstance(v, ctypes.Array):
            return [val(x) for x in v]
        return v

    return {n: val(getattr(m, n)) for n, _ in m._fields_ if not n.startswith("_")}


def watch(topics: list[Topic], timeout_s: float = 5.0) -> Iterator[tuple[str, ctypes.Structure]]:
    """(service, message) from several topics as they come, each topic in its order; sleeps
    in one iceoryx2 WaitSet on all their listeners (no busy poll); stops after ``timeout_s``
    without any message (the run ended)."""
    ws = iox2.WaitSetBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc)
    guards = [ws.attach_notification(t.listener) for t in topics]  # noqa: F841 (keep attached)
    quiet_since = time.monotonic()
    while True:
        got = False
        for t in topics:
            t.listener.try_wait()  # consume the wake-ups: the WaitSet would fire again
            while (m := t.try_receive()) is not None:
                got = True
                yield t.service, m
        now = time.monotonic()
        if got:
            quiet_since = now
        elif now - quiet_since >= timeout_s:
            return
        left = max(0.001, timeout_s - (now - quiet_since))
        ws.wait_and_process_with_timeout(iox2.Duration.from_secs_f64(left))


def join_run(
    run_id: Optional[str] = None,
    root: Optional[str] = None,
    node_name: str = "uuv-python",
) -> Run:
    """Joins a run: ``run_id`` and ``root`` default to ``UUV_RUN_ID`` and ``UUV_IPC_ROOT``
    (the root to ``<default root base>/<run id>``), as for the run's own processes."""
    run_id = run_id or os.environ.get(ENV_RUN_ID)
    if not run_id:
        raise BusError(
            f"no run id: pass one or set {ENV_RUN_ID} (the supervisor prints it: "
            "'run <id> folder ... ipc root <root> prefix ...')"
        )
    ok = len(run_id) <= 64 and all(c.isascii() and (c.isalnum() or c in "-_.") for c in run_id)
    if not ok:
        raise BusError(f"invalid run id {run_id!r}: use letters, digits, '-', '_' or '.'")
    root = root or os.environ.get(ENV_IPC_ROOT) or os.path.join(default_root_base(), run_id)
    if not os.path.isdir(root):
        raise BusError(f"run {run_id}: ipc root {root} is not a directory (is the run still going?)")
    # The run's files are private to its user (the Rust node sets umask 077 too).
    os.umask(0o077)
    cfg = iox2.config.default()
    cfg.global_cfg.prefix = iox2.FileName.new(f"uuv{run_id}_")
    cfg.global_cfg.root_path = iox2.Path.new(root)
    try:
        node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(node_name))
            .config(cfg)
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
    except Exception as e:
        raise BusError(f"cannot create iceoryx2 node {node_name} in run {run_id}: {e}") from e
    return Run(run_id, root, node)
