"""A hungry observer of a running mprd fleet, from the stock Zenoh client (eclipse-zenoh), for
the tests: it subscribes to everything under mprd/<fleet>/, prints "ready" once its first
sample arrived, and then asks for the drive data ten times every half second without reading
the answers (QUERIES of them pending). The test freezes it (SIGSTOP): its socket stops being
read while replies and samples pile up.

Usage: observer.py ENDPOINT FLEET QUERIES
"""
import sys
import time

import zenoh


def main():
    endpoint, fleet, queries = sys.argv[1], sys.argv[2], int(sys.argv[3])
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", '["%s"]' % endpoint)
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    session = zenoh.open(c)
    seen = []
    sub = session.declare_subscriber("mprd/%s/**" % fleet, lambda s: seen.append(len(s.payload)))
    while not seen:
        time.sleep(0.01)
    print("ready", flush=True)
    # Queries nobody reads the replies of: each handler keeps its query open until its reply
    # or its timeout; the newest `queries` are kept, ten more every half second.
    pending = []
    while True:
        pending.extend(session.get("mprd/%s/data" % fleet, timeout=60.0) for _ in range(10))
        del pending[:-queries]
        time.sleep(0.5)
        print("samples %d, pending data queries %d" % (len(seen), len(pending)), flush=True)
    del sub


if __name__ == "__main__":
    main()
