"""A peer that floods an unsecured mprd fleet with declarations, from the stock Zenoh client
(eclipse-zenoh), for the tests: for SECONDS it declares liveliness tokens, subscribers and
queryables under mprd/<fleet>/ at a steady rate (TOKENS, SUBSCRIBERS, QUERYABLES in all), keeps
them, prints one line per second, and then leaves (undeclaring everything as it closes).

Usage: flood.py ENDPOINT FLEET SECONDS TOKENS SUBSCRIBERS QUERYABLES
"""
import sys
import time

import zenoh


def main():
    endpoint, fleet = sys.argv[1], sys.argv[2]
    seconds, tokens, subs, queryables = float(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("connect/endpoints", '["%s"]' % endpoint)
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    session = zenoh.open(c)
    kept = []
    start = time.time()
    steps = max(1, int(seconds * 10))
    for step in range(steps):
        want = lambda total: total * (step + 1) // steps
        for i in range(len([k for k in kept if k[0] == "t"]), want(tokens)):
            kept.append(("t", session.liveliness().declare_token("mprd/%s/alive/flood-%d" % (fleet, i))))
        for i in range(len([k for k in kept if k[0] == "s"]), want(subs)):
            kept.append(("s", session.declare_subscriber("mprd/%s/flood/sub/%d" % (fleet, i), lambda s: None)))
        for i in range(len([k for k in kept if k[0] == "q"]), want(queryables)):
            kept.append(("q", session.declare_queryable("mprd/%s/flood/q/%d" % (fleet, i), lambda q: None)))
        if step % 10 == 0:
            print("t=%.0f s: %d declarations" % (time.time() - start, len(kept)), flush=True)
        time.sleep(max(0.0, start + (step + 1) * seconds / steps - time.time()))
    print("leaving with %d declarations" % len(kept), flush=True)
    for _, d in kept:
        d.undeclare()
    session.close()
    print("left", flush=True)


if __name__ == "__main__":
    main()
