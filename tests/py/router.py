"""A Zenoh router from the stock client (eclipse-zenoh opens a session in router mode), for the
tests: the zenohd of a deployment that links its nodes through routers, without installing
zenohd. It listens on LISTEN, connects to the CONNECT endpoints (other routers), prints
"router up" and runs until it is killed.

Usage: router.py LISTEN [CONNECT ...]
"""
import sys
import time

import zenoh


def main():
    listen, connect = sys.argv[1], sys.argv[2:]
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("listen/endpoints", '["%s"]' % listen)
    c.insert_json5("connect/endpoints", "[%s]" % ",".join('"%s"' % e for e in connect))
    c.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(c):
        print("router up", flush=True)
        while True:
            time.sleep(1)


if __name__ == "__main__":
    main()
