"""rclpy helpers shared by the dualstage nodes: QoS, the run id filter, the spin idiom."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import signal
import sys
import time
from typing import Any, Callable, Dict, Optional, Sequence

from rcl_interfaces.msg import ParameterDescriptor

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from dualstage_common import topics
from dualstage_common.cli import EXECUTOR_ENV, params_files, PROFILE_ENV
from dualstage_common.params import check_params_file, ParamError
from dualstage_common.plant_config import AXES, CoarseAxisConfig, FineAxisConfig, PlantConfig
from dualstage_common.plant_config import TimingConfig
from dualstage_common.run_scope import default_run_id, RUN_ID_PARAM, RunScope
from dualstage_common.scheduling import rt_priority_from_env, set_fifo_priority

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """
    SIGINT/SIGTERM as a flag: the spin loop sees it, ends, and only then is rclpy shut down.

    rclpy's own handlers shut the context down from inside the signal, while a callback may
    still publish: `[FATAL] Exception in ... callback: publisher's context is invalid`.
    Here the context stays valid until every node has left its loop and been destroyed.
    """

    def __init__(self) -> None:
        self.signal: Optional[int] = None
        self._previous: Dict[int, Any] = {}

    def install(self) -> 'StopRequest':
        """Install the handlers (main thread only); return self."""
        for sig in STOP_SIGNALS:
            self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.signal = signum

    @property
    def requested(self) -> bool:
        """Return True once a stop signal came."""
        return self.signal is not None

    def restore(self) -> None:
        """Put the previous handlers back."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def init_rclpy(args: Sequence[str], context=None) -> StopRequest:
    """rclpy.init without rclpy's signal handlers; return the StopRequest that replaces them."""
    from rclpy.signals import SignalHandlerOptions
    stop = StopRequest().install()
    rclpy.init(args=list(args), context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    return stop


def declare_run_scope(node: Node) -> RunScope:
    """
    Declare parameter run_id (default $DUALSTAGE_RUN_ID or '') and return the node's RunScope.

    The first foreign message of each topic is logged once (a second graph on the domain).
    """
    run_id = node.declare_parameter(RUN_ID_PARAM, default_run_id(), ParameterDescriptor(
        description='run this node belongs to: it publishes with this id and ignores (counts) '
        'messages of any other run; bringup sets a new one per run', read_only=True,
        dynamic_typing=True)).value
    logger = node.get_logger()
    return RunScope(str(run_id), lambda topic, theirs: logger.warning(
        f'{topic}: ignoring messages of run {theirs!r} (this run: {run_id!r}); another '
        'dualstage graph shares this ROS domain'))


def no_qos_events() -> SubscriptionEventCallbacks:
    """
    Return subscription event callbacks that take no QoS event, not even rclpy's defaults.

    Every /dualstage subscription uses them. rmw_fastrtps 8.4.3 (the Jazzy wheels) can
    deadlock when a QoS event is taken while samples are being lost: the executor's thread
    locks the event, then the reader (take_event -> get_sample_lost_status), while the
    middleware's receive thread locks the reader, then the event (on_sample_lost); fixed
    upstream in ros2/rmw_fastrtps#890. A node frozen so never returns to Python and
    ignores SIGINT/SIGTERM (seen in the recorder under a flood, docs/operations.md). Losses
    are found from step gaps instead (dualstage_bag.step_gaps, the lockstep re-sends).
    """
    return SubscriptionEventCallbacks(use_default_callbacks=False)


def qos_for(topic: str) -> QoSProfile:
    """Return the QoS of a /dualstage topic: reliable, volatile, KEEP_LAST(depth of topic)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=topics.QOS_DEPTH[topic],
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def spin_node(make_node: Callable[[], Node], ros_argv: Sequence[str]) -> int:
    """
    Initialise rclpy with ros_argv, spin the node that make_node builds, shut down cleanly.

    Jazzy idiom: init, spin, stop on Ctrl-C or external shutdown, try_shutdown in any case.
    A configuration error while building the node (ValueError) is one line on stderr and
    exit code 2: no node publishes with an invalid configuration.
    """
    return _run_node(make_node, ros_argv,
                     lambda node, executor, stop: spin_until_shutdown(executor, stop=stop))


def spin_until_shutdown(executor, period_s: float = 0.1,
                        stop: Optional[StopRequest] = None) -> None:
    """
    Serve callbacks until rclpy shuts down or `stop` is requested (SIGINT, SIGTERM).

    spin_once with a timeout rather than spin(): rclpy 7.1's EventsExecutor.spin() polls at
    100 % CPU even with nothing to do (measured: 2.0 s CPU in 2 s idle), which on a 2-core
    machine starves the rest of the graph; its spin_once(timeout) sleeps until work arrives.
    """
    while rclpy.ok(context=executor.context) and not (stop is not None and stop.requested):
        executor.spin_once(timeout_sec=period_s)


def run_until_done(make_node: Callable[[], Node], ros_argv: Sequence[str]) -> int:
    """
    Like spin_node, but the node runs itself (`node.spin(executor, should_stop)`).

    The exit code is the node's `exit_code` once its run ended (0 when it has none).
    """
    return _run_node(make_node, ros_argv, lambda node, executor, stop: node.spin(
        executor, lambda: stop.requested or not rclpy.ok()))


# A node's last words (on_stop_signal's event) must reach its subscribers before the node is
# destroyed: destroying a reliable writer drops what no reader has acknowledged yet. A
# fresh-clone run with both cores busy lost the governor's HALTED event after the 50 ms spin
# that used to be all the wait. Bounded, so that a reader gone for good cannot hold the exit;
# well inside bringup's SIGINT -> SIGTERM time (supervisor.Timeouts.int_s, 5 s).
LAST_WORDS_TIMEOUT_S = 1.0  # [s] wall


def wait_for_delivery(node: Any, timeout_s: float) -> bool:
    """
    Wait until every publisher of `node` has had its messages acknowledged, or `timeout_s`.

    One deadline for all the publishers (best-effort ones return at once). Return True if
    every one was acknowledged in time.
    """
    deadline = time.monotonic() + timeout_s
    acked = True
    for publisher in list(node.publishers):
        left_s = max(0.0, deadline - time.monotonic())
        acked = bool(publisher.wait_for_all_acked(Duration(nanoseconds=int(left_s * 1e9)))) \
            and acked
    return acked


def _run_node(make_node: Callable[[], Node], ros_argv: Sequence[str],
              body: Callable[[Node, SingleThreadedExecutor, StopRequest], None]) -> int:
    """
    Init (own signal handling), build, run `body`, then destroy and shut down in that order.

    Each --params-file is checked first: rcl would take an empty one silently and answer a
    binary one, a FIFO or an alias bomb with a traceback or a hang (one line, exit 2). A node
    with an `on_stop_signal(signal_name)` method gets it after its loop ended on
    SIGINT/SIGTERM, with the context still valid (e.g. to publish a last event).
    """
    for path in params_files(ros_argv):
        try:
            check_params_file(path)
        except ParamError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 2
    try:
        stop = init_rclpy(ros_argv)
    except RCLError as exc:
        print(f'error: ROS arguments refused by rcl: {str(exc).splitlines()[0]}',
              file=sys.stderr)
        return 2
    node = None
    try:
        try:
            node = make_node()
        except ValueError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 2
        executor = make_executor(os.environ.get(EXECUTOR_ENV, 'single'))
        executor.add_node(node)
        problems = set_fifo_priority(rt_priority_from_env())
        if problems:
            node.get_logger().warning(f'SCHED_FIFO not set: {problems[0]}')
        profile_dir = os.environ.get(PROFILE_ENV)
        if profile_dir:
            _profiled(body, node, executor, Path(profile_dir) / f'{node.get_name()}.prof',
                      stop)
        else:
            body(node, executor, stop)
        if stop.requested and hasattr(node, 'on_stop_signal'):
            node.on_stop_signal(signal.Signals(stop.signal).name)
            executor.spin_once(timeout_sec=0.05)
            wait_for_delivery(node, LAST_WORDS_TIMEOUT_S)
        return int(getattr(node, 'exit_code', 0))
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()


def make_executor(kind: str = 'single', context=None):
    """Return rclpy's SingleThreadedExecutor ('single') or its EventsExecutor ('events')."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind != 'single':
        raise ValueError(f'unknown executor {kind!r} (single or events)')
    return SingleThreadedExecutor(context=context)


def _profiled(body: Callable[[Node, SingleThreadedExecutor, StopRequest], None], node: Node,
              executor: SingleThreadedExecutor, out: Path, stop: StopRequest) -> None:
    """Run body under cProfile and dump the statistics to out (also on Ctrl-C)."""
    import cProfile
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        body(node, executor, stop)
    finally:
        profiler.disable()
        out.parent.mkdir(parents=True, exist_ok=True)
        profiler.dump_stats(str(out))


def declare_config(node: Node, cls: type, prefix: str) -> dict[str, Any]:
    """
    Declare every field of config dataclass cls as a read-only ROS parameter under prefix.

    Defaults, descriptions and ranges come from the dataclass (params.param_field); the
    typing is dynamic so that the dataclass, not rclpy, validates and reports a bad value.
    Return the flat dotted values (overrides from --params-file applied).
    """
    flat: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        meta = f.metadata or {}
        desc = ParameterDescriptor(
            description=str(meta.get('description', '')), read_only=True,
            dynamic_typing=True)
        name = f'{prefix}{f.name}'
        param = node.declare_parameter(name, f.default, desc)
        flat[name] = param.value
    return flat


def declare_plant(node: Node) -> PlantConfig:
    """Declare timing.*, coarse.{x,y}.* and fine.{x,y}.* and return the PlantConfig."""
    flat = declare_config(node, TimingConfig, 'timing.')
    for axis in AXES:
        flat.update(declare_config(node, CoarseAxisConfig, f'coarse.{axis}.'))
        flat.update(declare_config(node, FineAxisConfig, f'fine.{axis}.'))
    return PlantConfig.from_params(flat, f'{node.get_name()} node')
