"""
Reindex a recording whose writer died: make it readable by every MCAP and rosbag2 reader.

Like `ros2 bag reindex`: the messages of every complete chunk are kept; the summary,
Statistics, rosbag2 metadata record and metadata.yaml are written anew. The cut file is kept
beside it as <name>.mcap.truncated. A complete recording is left as it is.
"""

from __future__ import annotations

import sys
from typing import Sequence

from dualstage_bag import bag_reader
from dualstage_common.cli import make_parser, parse_args

MCAP_MAGIC = b'\x89MCAP0\r\n'   # the first bytes of every MCAP file (MCAP spec)

EXIT_OK = 0
EXIT_FAILED = 1   # not a recording, or unreadable
EXIT_USAGE = 2


def main(args: Sequence[str] | None = None) -> int:
    """Reindex each recording named on the command line; return the exit status."""
    parser = make_parser('reindex', __doc__)
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='bag directory (with metadata.yaml) or .mcap file')
    parser.add_argument('--no-keep', action='store_true',
                        help='delete the cut original instead of keeping <name>.truncated')
    options, _ = parse_args(parser, args)
    status = EXIT_OK
    for path in options.bags:
        try:
            mcap = bag_reader.resolve_mcap(path)
            with open(mcap, 'rb') as stream:
                if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    raise ValueError('not an MCAP file (no MCAP magic at its start)')
            was_complete = bag_reader.bag_summary(mcap).complete
            report = bag_reader.repair(mcap, keep_original=not options.no_keep)
        except (OSError, ValueError) as exc:
            print(f'reindex: error: {path}: {exc}', file=sys.stderr)
            status = EXIT_FAILED
            continue
        if was_complete:
            print(f'reindex: {mcap}: already complete ({report.messages} messages); unchanged')
        else:
            print(f'reindex: {mcap}: {report.messages} messages kept; summary, statistics and '
                  'metadata.yaml rewritten')
    return status


if __name__ == '__main__':
    raise SystemExit(main())
