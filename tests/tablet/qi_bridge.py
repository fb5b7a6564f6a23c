#!/usr/bin/env python3
"""The tablet page's way to a NAOqi session in the browser test.

    python3 qi_bridge.py --qi-url tcp://127.0.0.1:PORT --root WWW --port-file F

On Pepper the page's /libs/qi/2/qi.js talks to NAOqi through the robot's
QiMessaging web gateway; here a web server does that job for the page
served from WWW (laid out as the robot's: /apps/sar-adapt/, /libs/qi/2/):
it is a client of the NAOqi session at --qi-url (the fake Pepper, a real
libqi session) and carries the page's ALMemory calls to it:

    POST /qi/call       {"method": "getData" | "raiseEvent", "args": [...]}
                        -> {"ok": true, "value": ...} or {"ok": false, "error"}
    POST /qi/subscribe  {"key": K}: ALMemory.subscriber(K).signal.connect
    GET  /qi/events?since=N   events from N on (waits up to 1 s for one):
                        {"next": M, "events": [[key, value], ...]}

/qi/* answers 503 once the NAOqi session is gone (the page then hears
"disconnected"). It writes its port (a line) to --port-file when it
listens (libqi writes its own lines to stdout).
"""

import argparse
import json
import os
import sys
import threading

try:
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
except ImportError:  # pragma: no cover
    sys.exit("qi_bridge.py needs Python 3.7 or later")
from urllib.parse import parse_qs, urlparse

import qi

ALLOWED = ("getData", "raiseEvent")


class Bridge(object):
    def __init__(self, url):
        self.session = qi.Session()
        self.session.connect(url)
        self.memory = self.session.service("ALMemory")
        self.lock = threading.Condition()
        self.events = []
        self.subscribers = {}

    def up(self):
        try:
            return self.session.isConnected()
        except Exception:
            return False

    def call(self, method, args):
        if method not in ALLOWED:
            raise ValueError("ALMemory.%s is not bridged" % method)
        return getattr(self.memory, method)(*args)

    def subscribe(self, key):
        with self.lock:
            if key in self.subscribers:
                return
        sub = self.memory.subscriber(key)

        def on(value, key=key):
            with self.lock:
                self.events.append([key, value])
                self.lock.notify_all()

        sub.signal.connect(on)
        with self.lock:
            self.subscribers[key] = sub  # kept: a dropped subscriber stops

    def since(self, n):
        with self.lock:
            if len(self.events) <= n:
                self.lock.wait(1.0)
            return len(self.events), self.events[n:]


def handler(bridge, root):
    class Handler(SimpleHTTPRequestHandler):
        def __init__(self, *a, **kw):
            SimpleHTTPRequestHandler.__init__(self, *a, directory=root, **kw)

        def log_message(self, *a):
            pass

        def reply(self, code, obj):
            body = json.dumps(obj).encode("utf-8")
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def body(self):
            n = int(self.headers.get("Content-Length") or 0)
            return json.loads(self.rfile.read(n).decode("utf-8") or "{}")

        def do_GET(self):
            u = urlparse(self.path)
            if u.path == "/qi/events":
                if not bridge.up():
                    return self.reply(503, {"error": "NAOqi session lost"})
                n = int(parse_qs(u.query).get("since", ["0"])[0])
                nxt, evs = bridge.since(n)
                return self.reply(200, {"next": nxt, "events": evs})
            return SimpleHTTPRequestHandler.do_GET(self)

        def do_POST(self):
            if not bridge.up():
                return self.reply(503, {"error": "NAOqi session lost"})
            try:
                req = self.body()
                if self.path == "/qi/call":
                    value = bridge.call(req["method"], req.get("args", []))
                    return self.reply(200, {"ok": True, "value": value})
                if self.path == "/qi/subscribe":
                    bridge.subscribe(req["key"])
                    return self.reply(200, {"ok": True, "value": None})
                return self.reply(404, {"error": "no such call"})
            except Exception as e:
                return self.reply(200, {"ok": False, "error": str(e)})

    return Handler


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--qi-url", required=True)
    p.add_argument("--root", required=True)
    p.add_argument("--port-file", required=True)
    a = p.parse_args()
    bridge = Bridge(a.qi_url)
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler(bridge, os.path.abspath(a.root)))
    server.daemon_threads = True
    tmp = a.port_file + ".tmp"
    with open(tmp, "w") as f:
        f.write("%d\n" % server.server_address[1])
    os.rename(tmp, a.port_file)
    server.serve_forever()


if __name__ == "__main__":
    main()
