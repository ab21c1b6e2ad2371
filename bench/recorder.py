"""
Recorder throughput and kill loss: the speed figures the tests no longer assert.

1. Keeping up: a publisher process sends state, ref and fine_cmd (step = i) at RATE_HZ
   messages/s in all for DURATION_S into a recorder in this process (each executor): received,
   lost (counted from the steps), and how long after the last message the recorder had it.
2. SIGKILL under traffic: a recorder process is killed while KILL_RATE_HZ messages/s flow;
   lost = sent - recovered, against the flush bound FLUSH_PERIOD_S + TIMER_PERIOD_S of traffic.

Usage: python3 bench/recorder.py [--quick]
bench_section(quick) (bench/run_all.py): both; quick: 1 s instead of 2 s, single executor.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
import time

import bench_paths  # noqa: F401 - puts the sources (and tests/) on sys.path

from report_format import goal, print_section, section, table  # noqa: E402

RATE_HZ = 4000
DURATION_S = 2.0
KILL_RATE_HZ = 1500
NAMES = ('/dualstage/state', '/dualstage/ref', '/dualstage/fine_cmd')


def keep_up(executor_kind: str, duration_s: float) -> dict:
    """Measure one recorder (in this process) against the paced publisher process."""
    import rclpy
    from rclpy.context import Context

    from dualstage_common import topics
    from dualstage_bag.recorder_node import make_executor, RecorderNode
    from paced_publisher import go_when_matched, start_publisher
    import tempfile

    context = Context()
    rclpy.init(context=context)
    with tempfile.TemporaryDirectory(prefix='bench-recorder-') as tmp:
        recorder = RecorderNode(os.path.join(tmp, 'run'), context=context)
        executor = make_executor(executor_kind, context)
        executor.add_node(recorder)
        subs = [recorder.subs[list(topics.TOPIC_TYPES).index(t)] for t in NAMES]
        proc = start_publisher(RATE_HZ, duration_s)
        try:
            def matched() -> bool:
                executor.spin_once(timeout_sec=0.02)
                return all(sub.get_publisher_count() for sub in subs)
            go_when_matched(proc, matched)
            lines: list = []
            reader = threading.Thread(target=lambda: lines.append(proc.stdout.readline()),
                                      daemon=True)
            reader.start()
            while not lines:
                executor.spin_once(timeout_sec=0.02)
            sent_at = time.monotonic()
            sent, paced_s = int(lines[0].split()[1]), float(lines[0].split()[2])
            per_topic = sent // len(NAMES)
            deadline = sent_at + 60
            while not all(recorder.steps[t].last == per_topic - 1 for t in NAMES) and \
                    time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.02)
            behind_s = time.monotonic() - sent_at
            report = recorder.close()
        finally:
            proc.kill()
            proc.wait()
            executor.shutdown()
            recorder.destroy_node()
            rclpy.try_shutdown(context=context)
    return {'executor': executor_kind, 'sent': sent, 'paced_s': paced_s,
            'received': report['received_total'], 'lost': report['lost_total'],
            'behind_s': round(behind_s, 3), 'rate_hz': round(sent / paced_s)}


def kill_loss() -> dict:
    """SIGKILL a recorder process under KILL_RATE_HZ traffic; return sent/recovered/lost."""
    import subprocess
    import tempfile

    from dualstage_bag import bag_reader
    from dualstage_bag.recorder_node import FLUSH_PERIOD_S, TIMER_PERIOD_S
    from paced_publisher import (go_when_matched, read_sent, RECORDER, recorder_env,
                                 recorder_matched, start_publisher)
    with tempfile.TemporaryDirectory(prefix='bench-recorder-kill-') as tmp:
        out = os.path.join(tmp, 'run')
        rec = subprocess.Popen([*RECORDER, '--out', out], stdout=subprocess.PIPE, text=True,
                               env=recorder_env(), cwd=tmp)
        proc = start_publisher(KILL_RATE_HZ, 2.0)
        try:
            go_when_matched(proc, recorder_matched(rec))
            sent = read_sent(proc)   # right after the last message of the paced phase
            os.kill(rec.pid, signal.SIGKILL)
            rec.wait(timeout=30)
        finally:
            proc.kill()
            proc.wait()
            if rec.poll() is None:
                rec.kill()
                rec.wait()
            rec.stdout.close()
        recovered = sum(1 for _ in bag_reader.read_messages(out))
    bound = (FLUSH_PERIOD_S + TIMER_PERIOD_S) * KILL_RATE_HZ
    return {'sent': sent, 'recovered': recovered, 'lost': sent - recovered,
            'bound': bound, 'bound_s': FLUSH_PERIOD_S + TIMER_PERIOD_S}


def bench_section(quick: bool = False) -> dict:
    """Measure keeping up (each executor; quick: single, 1 s) and the kill loss."""
    duration = 1.0 if quick else DURATION_S
    kinds = ('single',) if quick else ('single', 'events')
    rows = [keep_up(kind, duration) for kind in kinds]
    kill = kill_loss()
    keep = table(f'Recorder keeping up with {RATE_HZ} msgs/s (state, ref, fine_cmd; publisher '
                 'in another process)',
                 ['executor', 'sent', 'paced s', 'msgs/s', 'received', 'lost',
                  'last one in after s'],
                 [[r['executor'], r['sent'], r['paced_s'], r['rate_hz'], r['received'],
                   r['lost'], r['behind_s']] for r in rows],
                 ['lost: counted by the recorder from the steps (tests/test_recorder.py checks '
                  'that received + lost = sent, whatever the speed)'])
    killed = table(f'SIGKILL under {KILL_RATE_HZ} msgs/s',
                   ['sent', 'recovered', 'lost', f'bound ({kill["bound_s"]:g} s of traffic)'],
                   [[kill['sent'], kill['recovered'], kill['lost'], round(kill['bound'])]],
                   ['the bound is the flush period plus the timer period; messages in flight '
                    'to the recorder at the kill count as lost too'])
    goals = [goal(f'{r["executor"]} executor: nothing lost at {RATE_HZ} msgs/s',
                  f'{r["lost"]} lost of {r["sent"]}', r['lost'] == 0) for r in rows]
    goals.append(goal('SIGKILL loses at most the flush bound of traffic (+150 in flight)',
                      f'{kill["lost"]} lost, bound {round(kill["bound"])}',
                      kill['lost'] <= kill['bound'] + 150,
                      'a loaded machine delays the flush timer'))
    return section('recorder', 'Recorder: throughput and SIGKILL loss', [keep, killed], goals,
                   {'keep_up': rows, 'kill': kill})


def main(argv: list[str] | None = None) -> int:
    """Run the section and print it."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true')
    args = parser.parse_args(argv)
    print_section(bench_section(args.quick))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
