"""Independent check of our MCAP files with the reference Python reader (the `mcap` package).

Usage: python3 tests/check_mcap.py FILE.mcap [EXPECTED_MESSAGE_ENCODING]
Reads the summary and every message; for JSON files, parses every message.
"""
import json
import sys

from mcap.reader import make_reader


def main() -> int:
    path = sys.argv[1]
    expected = sys.argv[2] if len(sys.argv) > 2 else None
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            print(f"{path}: no summary or statistics")
            return 1
        encodings = {c.message_encoding for c in summary.channels.values()}
        if expected and encodings != {expected}:
            print(f"{path}: message encodings {encodings}, expected {expected}")
            return 1
        count = 0
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                json.loads(message.data)
            count += 1
        if count != summary.statistics.message_count:
            print(f"{path}: read {count} messages, summary says {summary.statistics.message_count}")
            return 1
        print(f"{path}: {count} messages on {len(summary.channels)} channels read by the reference reader")
    return 0


if __name__ == "__main__":
    sys.exit(main())
