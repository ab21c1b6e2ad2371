"""
Is a ROS domain in use? Look at its graph (nodes, /dualstage topics) for a few seconds.

Run by bringup as a child process (`python -m dualstage_bringup.ros_graph_probe --domain N`)
so that bringup itself never holds a DDS participant while it forks the graph's processes.
Prints one JSON object: {"domain": N, "nodes": [...], "dualstage_topics": [...]}.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Dict, List, Sequence

from dualstage_common import topics

PROBE_NODE = 'dualstage_domain_probe'
# A participant that joins sees an existing one at the latter's next announcement (Fast DDS:
# every 3 s; measured here up to 2.7 s on localhost), so the probe listens a little longer.
DEFAULT_WAIT_S = 3.5


def probe(domain_id: int, wait_s: float = DEFAULT_WAIT_S) -> Dict[str, object]:
    """
    Return the nodes and /dualstage topics seen on domain_id within wait_s.

    Stops early once a /dualstage topic is seen. Only live participants answer discovery,
    so the nodes of a graph killed before are not seen.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    rclpy.init(args=[], context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(PROBE_NODE, context=context,
                                 enable_rosout=False, start_parameter_services=False)
        nodes: List[str] = []
        found: List[str] = []
        deadline = time.monotonic() + wait_s
        while True:
            nodes = sorted({(ns.rstrip('/') + '/' + name) for name, ns in
                            node.get_node_names_and_namespaces() if name != PROBE_NODE})
            found = sorted(name for name, _ in node.get_topic_names_and_types()
                           if name.startswith(topics.NAMESPACE + '/'))
            if found or time.monotonic() >= deadline:
                break
            time.sleep(0.1)
        node.destroy_node()
        return {'domain': domain_id, 'nodes': nodes, 'dualstage_topics': found}
    finally:
        rclpy.try_shutdown(context=context)


def main(args: Sequence[str] | None = None) -> int:
    """Print the probe of --domain as JSON; exit 0 (1 if rclpy fails)."""
    parser = argparse.ArgumentParser(prog='ros_graph_probe', description=__doc__.split('\n')[1])
    parser.add_argument('--domain', type=int, required=True)
    parser.add_argument('--wait', type=float, default=DEFAULT_WAIT_S)
    options = parser.parse_args(args)
    try:
        result = probe(options.domain, options.wait)
    except Exception as exc:  # noqa: BLE001 - one line for bringup to show
        print(json.dumps({'domain': options.domain, 'error': f'{type(exc).__name__}: {exc}'}))
        return 1
    print(json.dumps(result), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
