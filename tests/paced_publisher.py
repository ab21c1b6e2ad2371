"""
Test helpers shared by the recorder and replay tests (and bench/recorder.py): a paced
publisher process, a recorder process, waits by progress (matching, durable counts).
"""

import os
from pathlib import Path
import subprocess
import sys
import textwrap
import time

ROOT = Path(__file__).resolve().parent.parent
SOURCE_PATHS = [str(ROOT / p) for p in ('dualstage_common', 'dualstage_sim', 'dualstage_bag',
                                        'dualstage_bringup')]
RECORDER = [sys.executable, '-m', 'dualstage_bag.recorder_node']


# Publisher process: paced messages on state/ref/fine_cmd (the 1/Tf topics), step = i and
# stamp = i ms on each. It prints 'matched' once it sees the recorder, then waits for a line
# on stdin (go: the test saw the recorder match it too, discovery being two-sided), and
# prints 'sent N seconds' after the paced phase. With burst > 0 it then
# waits for a line on stdin and sends `burst` more messages per topic at once ('sent N').
# argv: rate_hz duration_s burst skip (every skip-th step is not sent: a loss upstream of
# the recorder; 0: none). Its publishers keep DEPTH messages: a recorder that falls behind
# on a loaded machine still gets everything (reliable), so what these tests count is the
# recorder's work, not the publisher's history.
PUBLISHER = textwrap.dedent("""
    import sys, time
    sys.path[:0] = sys.argv[5:]
    import rclpy
    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_bag.recorder_node import message_class
    rate, duration, burst, skip = (float(sys.argv[1]), float(sys.argv[2]),
                                   int(sys.argv[3]), int(sys.argv[4]))
    rclpy.init()
    node = rclpy.create_node('paced_talker')
    names = (topics.STATE, topics.REF, topics.FINE_CMD)
    def deep(qos):
        qos.depth = 20000
        return qos
    pubs = [node.create_publisher(message_class(topics.TOPIC_TYPES[t]), t, deep(qos_for(t)))
            for t in names]
    msgs = [message_class(topics.TOPIC_TYPES[t])() for t in names]
    deadline = time.monotonic() + 120
    while not all(p.get_subscription_count() for p in pubs):
        assert time.monotonic() < deadline, 'no recorder'
        time.sleep(0.01)
    print('matched', flush=True)
    sys.stdin.readline()  # go: the recorder has matched these publishers too
    i = 0
    def send(count):
        global i
        for _ in range(count):
            for pub, msg in zip(pubs, msgs):
                msg.step = i
                msg.header.stamp.sec, ns = divmod(i * 1_000_000, 1_000_000_000)
                msg.header.stamp.nanosec = ns
                if not (skip and i % skip == skip - 1):
                    pub.publish(msg)
            i += 1
    n = int(rate * duration / len(pubs))
    start = time.monotonic()
    while i < n:
        due = min(n, int((time.monotonic() - start) * rate / len(pubs)) + 1)
        send(due - i)
        time.sleep(0.0005)
    sent = i * len(pubs) - (len(pubs) * (i // skip) if skip else 0)
    print('sent', sent, round(time.monotonic() - start, 3), flush=True)
    if burst:
        sys.stdin.readline()
        send(burst)
        print('sent', i * len(pubs), flush=True)
    sys.stdin.readline()  # keep the publishers until the test says so
""")


def start_publisher(rate_hz, duration_s, burst=0, skip=0):
    """Start the paced publisher process."""
    return subprocess.Popen(
        [sys.executable, '-c', PUBLISHER, str(rate_hz), str(duration_s), str(burst),
         str(skip), *SOURCE_PATHS],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)


def go_when_matched(proc, matched):
    """Wait for the publisher's 'matched', then until matched() (the recorder's side): go."""
    line = proc.stdout.readline()
    assert line.startswith('matched'), f'publisher: {line!r}'
    deadline = time.monotonic() + 120
    while not matched():
        assert time.monotonic() < deadline, 'the recorder did not match the publisher'
    proc.stdin.write('go\n')
    proc.stdin.flush()


def recorder_matched(rec, names=('/dualstage/state', '/dualstage/ref', '/dualstage/fine_cmd')):
    """Return a matched() for go_when_matched: reads the recorder's 'matched TOPIC' lines."""
    seen = set()

    def matched():
        while not seen >= set(names):
            line = rec.stdout.readline()
            assert line, 'recorder exited before it matched'
            parts = line.split()
            if line.startswith('recorder: matched') and parts[3] != '(0':
                seen.add(parts[2])
        return True
    return matched


def durable_count(out):
    """Return message_count of a bag's metadata.yaml (what is flushed), 0 before the first."""
    import yaml
    meta = out / 'metadata.yaml'
    try:
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
    except (OSError, TypeError, KeyError, yaml.YAMLError):
        return 0
    return int(info['message_count'])


def wait_durable(out, count, proc=None, cap_s=120.0):
    """Wait until the bag's metadata says `count` messages are durable (progress, capped)."""
    deadline = time.monotonic() + cap_s
    while durable_count(out) < count:
        assert time.monotonic() < deadline, f'{durable_count(out)} of {count} durable'
        assert proc is None or proc.poll() is None, 'recorder exited'
        time.sleep(0.05)


def read_sent(proc):
    """Return the count of the next 'sent N ...' line of the publisher."""
    line = proc.stdout.readline()
    assert line.startswith('sent'), f'publisher: {line!r}'
    return int(line.split()[1])



def recorder_env():
    """Return the environment of a recorder subprocess: the source trees first."""
    path = os.pathsep.join([*SOURCE_PATHS, *filter(None, [os.environ.get('PYTHONPATH')])])
    return dict(os.environ, PYTHONPATH=path)
