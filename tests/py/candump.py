"""Reads mprd's CAN logs with python-can's reader of can-utils' `candump -l` format (the reader
SavvyCAN's and cantools' users rely on), and prints what they hold as JSON:

    python candump.py LOG...

For each file: the frames, whether their times never go back, the channels, every identifier's
count, and the SYNC (0x080) times in seconds. A line the reader cannot parse fails the script.
"""
import json
import sys

import can


def read(path):
    frames, monotonic, last = 0, True, None
    channels, ids, syncs, bad = set(), {}, [], []
    for msg in can.CanutilsLogReader(path):
        frames += 1
        if last is not None and msg.timestamp < last:
            monotonic = False
        last = msg.timestamp
        channels.add(str(msg.channel))
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame or msg.dlc > 8 or len(msg.data) != msg.dlc:
            if len(bad) < 10:
                bad.append(str(msg))
        key = f"{msg.arbitration_id:03X}"
        ids[key] = ids.get(key, 0) + 1
        if msg.arbitration_id == 0x080:
            syncs.append(msg.timestamp)
    return {"frames": frames, "monotonic": monotonic, "channels": sorted(channels), "ids": ids,
            "sync_times": syncs, "not_classic_11_bit": bad}


def main():
    print(json.dumps({path: read(path) for path in sys.argv[1:]}))


if __name__ == "__main__":
    main()
