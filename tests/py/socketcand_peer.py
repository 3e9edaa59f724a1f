"""A CAN peer on a socketcand server through python-can's own `socketcand` interface (the
client mprd did not write), for the hub tests:

    python socketcand_peer.py HOST PORT CHANNEL SEND RECEIVE

sends SEND frames (identifier 0x100 + i, data i, i+1, ... of i % 9 bytes), then receives
RECEIVE frames (at most 10 s) and prints them as JSON: [[identifier, "hex data", timestamp], ...].
"""
import json
import sys
import time

import can


def main():
    host, port, channel, send, receive = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
    bus = can.Bus(interface="socketcand", host=host, port=port, channel=channel, tcp_tune=True)
    try:
        for i in range(send):
            data = bytes((i + j) & 0xFF for j in range(i % 9))
            bus.send(can.Message(arbitration_id=0x100 + i, data=data, is_extended_id=False))
        got, until = [], time.time() + 10
        while len(got) < receive and time.time() < until:
            msg = bus.recv(timeout=0.5)
            if msg is not None:
                got.append([msg.arbitration_id, msg.data.hex(), msg.timestamp])
        print(json.dumps(got))
    finally:
        bus.shutdown()


if __name__ == "__main__":
    main()
