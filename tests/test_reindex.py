"""The reindex executable (dualstage_bag reindex): a bag whose writer died, made readable."""

import os
from pathlib import Path
import signal
import subprocess
import sys

from test_bag_writer import prefix, write_demo_bag, WRITER_SCRIPT  # noqa: F401 (fixture)

from dualstage_bag import bag_reader, reindex_cli

ROOT = Path(__file__).resolve().parent.parent


def _killed_bag(tmp_path, prefix_dir, messages=300):
    """Return a bag directory whose writer was SIGKILLed after `messages` durable ones."""
    out = tmp_path / 'killed'
    script = tmp_path / 'writer.py'
    script.write_text(WRITER_SCRIPT.format(sim=str(ROOT / 'dualstage_bag'), out=str(out),
                                           prefix=prefix_dir))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        flushed = 0
        while flushed < messages:
            line = proc.stdout.readline()
            assert line, 'writer died'
            flushed = int(line)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    return out


def test_reindex_makes_a_killed_bag_readable_by_rosbags(tmp_path, prefix, capsys):
    from rosbags.highlevel import AnyReader

    out = _killed_bag(tmp_path, prefix)
    assert not bag_reader.bag_summary(out).complete
    durable = sum(1 for _ in bag_reader.read_messages(out))
    assert reindex_cli.main([str(out)]) == 0
    assert 'messages kept' in capsys.readouterr().out
    summary = bag_reader.bag_summary(out)
    assert summary.complete and summary.message_count == durable
    assert (out / 'killed_0.mcap.truncated').is_file()
    with AnyReader([out]) as reader:
        assert sum(1 for _ in reader.messages()) == durable


def test_reindex_leaves_a_complete_bag_unchanged(tmp_path, prefix, capsys):
    bag = tmp_path / 'bag'
    write_demo_bag(bag, prefix, n=20).close()
    mcap = bag_reader.resolve_mcap(bag)
    before = mcap.read_bytes()
    assert reindex_cli.main([str(bag)]) == 0
    assert 'already complete' in capsys.readouterr().out
    assert mcap.read_bytes() == before


def test_reindex_refuses_what_is_not_a_recording(tmp_path, capsys):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    assert reindex_cli.main([str(junk), str(tmp_path / 'missing')]) == 1
    err = capsys.readouterr().err
    assert 'junk.mcap' in err and 'missing' in err
