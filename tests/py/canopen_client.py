"""python-canopen (an independent CANopen stack) as SDO client and NMT master of one simulated
drive on a socketcand server (mprd-can-hub), through python-can's socketcand interface:

    python canopen_client.py HOST PORT CHANNEL NODE

reads the device type (0x1000), the identity (0x1018), the TPDO1 mapping and transmission type
(0x1A00, 0x1800) and the heartbeat consumer entry (0x1016) as mprd's driver left them; reads an
object the drive does not have (an SDO abort); switches the drive's heartbeat on (0x1017) and
waits for it; resets the drive's communication (NMT 0x82), waits for its boot-up and reads the
heartbeat time again. Prints everything as one JSON object.
"""
import json
import struct
import sys

import canopen


def u(node, index, sub):
    """An SDO upload without an object dictionary: the bytes the server indicated, as an integer."""
    data = node.sdo.upload(index, sub)
    return {"size": len(data), "value": int.from_bytes(data, "little")}


def main():
    host, port, channel, node_id = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
    network = canopen.Network()
    network.connect(interface="socketcand", host=host, port=port, channel=channel)
    out = {}
    try:
        node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 2.0
        out["device_type"] = u(node, 0x1000, 0)
        out["identity"] = [u(node, 0x1018, s) for s in range(5)]
        out["mapping"] = [u(node, 0x1A00, s) for s in range(4)]
        out["transmission"] = u(node, 0x1800, 2)
        out["consumer"] = u(node, 0x1016, 1)
        try:
            node.sdo.upload(0x2345, 0)
            out["missing"] = None
        except canopen.SdoAbortedError as e:
            out["missing"] = e.code
        try:
            node.sdo.download(0x1018, 1, struct.pack("<L", 7))
            out["read_only"] = None
        except canopen.SdoAbortedError as e:
            out["read_only"] = e.code
        node.sdo.download(0x1017, 0, struct.pack("<H", 20))
        out["heartbeat_state"] = node.nmt.wait_for_heartbeat(timeout=2.0)
        node.nmt.send_command(0x82)
        node.nmt.wait_for_bootup(timeout=2.0)
        out["booted"] = True
        out["heartbeat_after_reset"] = u(node, 0x1017, 0)
        out["consumer_after_reset"] = u(node, 0x1016, 1)
    except Exception as e:  # reported to the test with what was read before it
        out["error"] = f"{type(e).__name__}: {e}"
    finally:
        network.disconnect()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
