#!/usr/bin/env python3
"""The shim against a scripted daemon: protocol, bad commands, NAOqi's
errors, a NAOqi restart, a daemon restart, SIGTERM.

    python3 shim_protocol_check.py --dir TMPDIR [--python PY]

Plays the daemon with pyzmq (binds PULL on events, PUSH on commands, as
the daemon does), runs fake_pepper.py and the shim (assets/shim/sar_shim.py)
as processes, and checks what comes back. Prints one line per check and a
closing `N passed, M failed`; exits 1 if any failed.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import msgpack
import zmq

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
SHIM = os.path.join(REPO, "assets", "shim", "sar_shim.py")
FAKE = os.path.join(HERE, "fake_pepper.py")
SCALE = 10.0
PROTOCOL = 2

passed, failed = [], []


def check(name, cond, detail=""):
    if cond:
        passed.append(name)
        print("ok   - %s" % name, flush=True)
    else:
        failed.append(name)
        print("FAIL - %s: %s" % (name, detail), flush=True)
    return cond


class Daemon:
    """The daemon's side of the two pipes."""

    def __init__(self, d):
        self.ctx = zmq.Context()
        self.dir = d
        self.inbox = []
        self.bind()

    def bind(self):
        self.pull = self.ctx.socket(zmq.PULL)
        self.push = self.ctx.socket(zmq.PUSH)
        for s in (self.pull, self.push):
            s.setsockopt(zmq.LINGER, 0)
        # Never hang the check on a shim that stopped reading.
        self.push.setsockopt(zmq.SNDTIMEO, 3000)
        for name in ("events", "commands"):
            p = os.path.join(self.dir, name + ".sock")
            if os.path.exists(p):
                os.unlink(p)
        self.pull.bind("ipc://%s/events.sock" % self.dir)
        self.push.bind("ipc://%s/commands.sock" % self.dir)

    def close(self):
        self.pull.close(0)
        self.push.close(0)

    def send(self, obj):
        self.send_raw([msgpack.packb(obj, use_bin_type=True)])

    def send_raw(self, frames):
        try:
            self.push.send_multipart(frames)
        except zmq.Again:
            check("command pipe accepts a message", False, "send timed out: the shim is not reading")

    def pump(self, seconds):
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            if self.pull.poll(int(left * 1000) + 1):
                while True:
                    try:
                        data = self.pull.recv(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    self.inbox.append((time.monotonic(), data, msgpack.unpackb(data, raw=False)))

    def wait_for(self, pred, seconds):
        """The first message (after those already seen) matching pred."""
        end = time.monotonic() + seconds
        seen = 0
        while True:
            for i in range(seen, len(self.inbox)):
                if pred(self.inbox[i][2]):
                    m = self.inbox.pop(i)
                    return m[2]
            seen = len(self.inbox)
            left = end - time.monotonic()
            if left <= 0:
                return None
            self.pump(min(left, 0.05))

    def drain(self):
        self.pump(0.01)
        out = [m[2] for m in self.inbox]
        self.inbox = []
        return out


def sigterm(p, seconds=8):
    """SIGTERM to a process; its exit status, or None if it did not exit."""
    p.send_signal(signal.SIGTERM)
    try:
        return p.wait(seconds)
    except subprocess.TimeoutExpired:
        return None


def reply_for(i):
    return lambda m: m.get("type") == "reply" and m.get("id") == i


def calls(path):
    out = []
    if os.path.exists(path):
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                try:
                    out.append(json.loads(line))
                except ValueError:
                    pass
    return out


def start_fake(py, d, n, listen="tcp://127.0.0.1:0", extra=()):
    out = open(os.path.join(d, "fake%d.out" % n), "w")
    err = open(os.path.join(d, "fake%d.log" % n), "w")
    p = subprocess.Popen([py, FAKE, "--listen", listen, "--seed", "5", "--time-scale", str(SCALE),
                          "--calls", os.path.join(d, "fake%d.calls.jsonl" % n),
                          "--truth", os.path.join(d, "fake%d.truth.jsonl" % n)] + list(extra),
                         stdout=out, stderr=err, stdin=subprocess.DEVNULL)
    path = os.path.join(d, "fake%d.out" % n)
    end = time.monotonic() + 15
    while time.monotonic() < end:
        with open(path) as fh:
            line = fh.readline()
        if line.endswith("\n"):
            return p, line.strip()
        if p.poll() is not None:
            break
        time.sleep(0.05)
    raise SystemExit("fake_pepper did not start: see %s" % os.path.join(d, "fake%d.log" % n))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", required=True)
    ap.add_argument("--python", default=sys.executable)
    opts = ap.parse_args()
    d = opts.dir
    os.makedirs(d, exist_ok=True)
    py = opts.python
    daemon = Daemon(d)
    fake, url = start_fake(py, d, 1)
    shim_log = open(os.path.join(d, "shim.log"), "w")
    shim = subprocess.Popen([py, SHIM, "--qi-url", url, "--events", "ipc://%s/events.sock" % d,
                             "--commands", "ipc://%s/commands.sock" % d, "--log-level", "debug"],
                            stdout=shim_log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    fake2 = None
    try:
        run(daemon, d, py, url, shim)
        fake.send_signal(signal.SIGKILL)
        fake.wait()
        # NAOqi gone: the shim stops heartbeating (its heartbeat means "the
        # robot can act") but keeps answering commands, with errors.
        time.sleep(1.0)  # the shim notices within a poll or two
        daemon.drain()
        daemon.pump(2.0)
        hbs = [m for m in daemon.drain() if m.get("type") == "heartbeat"]
        check("no heartbeats while NAOqi is down", len(hbs) == 0, "%d heartbeats in 2 s" % len(hbs))
        daemon.send({"type": "say", "id": 300, "text": "nessuno?",
                     "volume": 80, "speed": 100, "pitch": 100})
        r = daemon.wait_for(reply_for(300), 3)
        check("a command while NAOqi is down gets an error reply, code naoqi_down",
              r is not None and r["ok"] is False and "NAOqi" in (r["error"] or "")
              and r.get("code") == "naoqi_down", repr(r))
        daemon.send({"type": "hello", "protocol": PROTOCOL, "software": "check-daemon"})
        check("no hello while NAOqi is down", daemon.wait_for(lambda m: m.get("type") == "hello", 1.0) is None)
        # NAOqi back on the same port, now with a tablet.
        fake2, url2 = start_fake(py, d, 2, listen=url, extra=["--tablet"])
        check("fake Pepper restarted on the same port", url2 == url, "%s != %s" % (url2, url))
        h = daemon.wait_for(lambda m: m.get("type") == "hello" and "tablet" in m.get("capabilities", []), 20)
        check("after NAOqi came back: hello with the tablet capability", h is not None, "no hello")
        hb = daemon.wait_for(lambda m: m.get("type") == "heartbeat", 2)
        check("heartbeats again once NAOqi is back", hb is not None, "none in 2 s")
        c2 = calls(os.path.join(d, "fake2.calls.jsonl"))
        subs = set((c["service"], c["method"]) for c in c2)
        check("re-subscribed after the NAOqi restart",
              ("ALMemory", "subscriber") in subs and ("ALSpeechRecognition", "subscribe") in subs
              and ("ALGazeAnalysis", "subscribe") in subs and ("ALFaceDetection", "subscribe") in subs,
              sorted(subs))
        daemon.send({"type": "tablet", "id": 301, "text": "Tiramisù\n<b>500 g</b>", "image": None,
                     "options": ["uova", "zucchero", "caffè"]})
        r = daemon.wait_for(reply_for(301), 5)
        check("tablet text with ALTabletService", r is not None and r["ok"], repr(r))
        daemon.send({"type": "tablet", "id": 302, "image": "http://198.18.0.1/img/t.png"})
        r = daemon.wait_for(reply_for(302), 5)
        check("tablet image", r is not None and r["ok"], repr(r))
        c2 = calls(os.path.join(d, "fake2.calls.jsonl"))
        shows = [c for c in c2 if c["method"] == "showWebview"]
        check("tablet: the project's page shown with showWebview(url), once per NAOqi connection",
              [c["args"] for c in shows] == [["http://198.18.0.1/apps/sar-adapt/index.html"]], shows)
        state = json.dumps({"daemon": "idle", "participants": [{"id": "P01"}]})
        daemon.send({"type": "publish", "id": 303, "key": "SarAdapt/State", "value": state})
        r = daemon.wait_for(reply_for(303), 5)
        check("publish: reply ok", r is not None and r["ok"], repr(r))
        daemon.send({"type": "publish", "id": 304, "key": "ALTextToSpeech/TextDone", "value": "1"})
        r = daemon.wait_for(reply_for(304), 5)
        check("publish: a key that is not SarAdapt/ is refused", r is not None and not r["ok"], repr(r))
        daemon.send({"type": "publish", "id": 305, "key": "SarAdapt/State", "value": "x" * (32 * 1024 + 1)})
        r = daemon.wait_for(reply_for(305), 5)
        check("publish: a value over 32 KiB is refused", r is not None and not r["ok"], repr(r))
        c2 = calls(os.path.join(d, "fake2.calls.jsonl"))
        raised = [c["args"] for c in c2 if c["method"] == "raiseEvent" and c["args"][0] != "SarAdapt/Tablet"]
        check("publish: ALMemory.raiseEvent(key, value), only for the valid one",
              raised == [["SarAdapt/State", state]], raised)
        check("tablet: never executeJS into whatever page is loaded",
              not [c for c in c2 if c["method"] in ("executeJS", "showImage")])
        pages = [json.loads(c["args"][1]) for c in c2
                 if c["method"] == "raiseEvent" and c["args"][0] == "SarAdapt/Tablet"]
        check("tablet: question and options published to the page as JSON through ALMemory",
              pages[:1] == [{"text": "Tiramisù\n<b>500 g</b>", "image": None,
                             "options": ["uova", "zucchero", "caffè"]}]
              and pages[1:2] == [{"text": None, "image": "http://198.18.0.1/img/t.png", "options": []}],
              pages)
        # The daemon goes away and comes back: the shim reconnects by itself.
        daemon.close()
        time.sleep(1.0)
        daemon.bind()
        hb = daemon.wait_for(lambda m: m.get("type") == "heartbeat", 5)
        check("heartbeats reach a restarted daemon", hb is not None, "none in 5 s")
        daemon.send({"type": "hello", "protocol": PROTOCOL, "software": "check"})
        check("hello to a restarted daemon", daemon.wait_for(lambda m: m.get("type") == "hello", 3) is not None)
        check("the shim is still running", shim.poll() is None, "exit %s" % shim.poll())
        # SIGTERM in a session: the robot is given back too.
        daemon.send({"type": "session", "id": 303, "active": True})
        r = daemon.wait_for(reply_for(303), 10)
        check("session on the restarted NAOqi", r is not None and r["ok"], repr(r))
        # SIGTERM: unsubscribe and exit 0.
        rc = sigterm(shim)
        check("SIGTERM: the shim exits 0", rc == 0, "exit %s" % rc)
        c2 = calls(os.path.join(d, "fake2.calls.jsonl"))
        # (after the last subscribe: the shim also drops a stale subscription
        # under its name before subscribing)
        last_sub = max(c["t"] for c in c2 if c["method"] == "subscribe")
        uns = set(c["service"] for c in c2 if c["method"] == "unsubscribe" and c["args"] == ["sar_shim"]
                  and c["t"] > last_sub)
        states = [c["args"] for c in c2 if c["method"] == "setState"]
        check("SIGTERM during a session: Autonomous Life given back", states[-2:] == [["disabled"], ["solitary"]],
              states)
        check("SIGTERM: every extractor and the speech recognition unsubscribed",
              uns == set(["ALPeoplePerception", "ALGazeAnalysis", "ALFaceCharacteristics", "ALFaceDetection",
                          "ALSpeechRecognition"]),
              sorted(uns))
    finally:
        for p in (shim, fake, fake2):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        daemon.close()
    grammar(py, d)
    print("%d passed, %d failed" % (len(passed), len(failed)))
    return 1 if failed else 0


def grammar(py, top):
    """The recogniser's grammar failure, its workaround, and a stale
    subscription left under the shim's name by a run that died."""
    for case, extra in (("stale", ["--life", "disabled", "--stale-subscription", "sar_shim", "--grammar-bug", "2"]),
                        ("stuck", ["--life", "disabled", "--grammar-bug", "2", "--grammar-stuck"]),
                        ("leave", [])):
        d = os.path.join(top, case)
        os.makedirs(d)
        daemon = Daemon(d)
        fake, url = start_fake(py, d, 1, extra=["--no-person"] + extra)
        shim = subprocess.Popen([py, SHIM, "--qi-url", url, "--events", "ipc://%s/events.sock" % d,
                                 "--commands", "ipc://%s/commands.sock" % d, "--log-level", "debug"]
                                + (["--autonomous-life", "leave"] if case == "leave" else []),
                                stdout=open(os.path.join(d, "shim.log"), "w"), stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        try:
            if hello_handshake(daemon, 15) is None:
                check("%s: hello" % case, False, "no hello")
                continue
            log = os.path.join(d, "fake1.calls.jsonl")
            daemon.send({"type": "session", "id": 9, "active": True})
            daemon.wait_for(reply_for(9), 10)
            daemon.send({"type": "set_language", "id": 1, "language": "Italian"})
            daemon.wait_for(reply_for(1), 5)
            if case == "leave":
                touched = [c for c in calls(log) if c["service"] in ("ALAutonomousLife", "ALBasicAwareness")
                           and c["method"].startswith("set")]
                check("--autonomous-life leave: neither life nor awareness touched", not touched, touched)
                daemon.send({"type": "set_vocabulary", "id": 2, "words": ["uno"], "word_spotting": False})
                r = daemon.wait_for(reply_for(2), 10)
                check("life left on: its dialog holds the recogniser (code grammar)",
                      r is not None and not r["ok"] and r.get("code") == "grammar", repr(r))
                continue
            if case == "stale":
                asr = [(c["method"], c["args"]) for c in calls(log) if c["service"] == "ALSpeechRecognition"]
                first = asr.index(("subscribe", ["sar_shim"])) if ("subscribe", ["sar_shim"]) in asr else -1
                check("stale: the subscription a dead run left under the shim's name is dropped first",
                      0 < first and ("unsubscribe", ["sar_shim"]) in asr[:first], asr[:6])
            replies = []
            for i, words in ((2, ["uno", "due"]), (3, ["tre", "quattro"]), (4, ["cinque"])):
                n0 = len(calls(log))
                daemon.send({"type": "set_vocabulary", "id": i, "words": words, "word_spotting": False})
                r = daemon.wait_for(reply_for(i), 10)
                replies.append((r, [(c["method"], c["args"]) for c in calls(log)[n0:]
                                    if c["service"] == "ALSpeechRecognition"
                                    and c["method"] in ("pause", "setVocabulary", "setLanguage")]))
            (r1, _), (r2, seq2), (r3, _) = replies
            if case == "stale":
                check("stale: the first vocabulary is taken", r1 is not None and r1["ok"], repr(r1))
                check("grammar failure (every 2nd call): worked around by switching the language away and back",
                      r2 is not None and r2["ok"]
                      and [m for m, _ in seq2] == ["pause", "setVocabulary", "setLanguage", "setLanguage",
                                                   "setVocabulary", "pause"]
                      and seq2[2][1] != ["Italian"] and seq2[3][1] == ["Italian"], "%r %r" % (r2, seq2))
                check("grammar workaround: the next vocabularies work again", r3 is not None and r3["ok"], repr(r3))
            else:
                check("stuck grammar: the reply says code grammar, not a plain failure",
                      r2 is not None and not r2["ok"] and r2.get("code") == "grammar"
                      and "modifiable_grammar" in (r2["error"] or ""), repr(r2))
                check("stuck grammar: the recogniser is resumed all the same",
                      seq2[-1:] == [("pause", [False])], seq2)
        finally:
            for p in (shim, fake):
                if p.poll() is None:
                    p.kill()
                    p.wait()
            daemon.close()


def hello_handshake(daemon, seconds):
    """As the daemon does: hello every 0.5 s until the shim's hello comes
    (its own first hello may be lost: ZMQ_IMMEDIATE queues nothing before
    the connection is up)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        daemon.send({"type": "hello", "protocol": PROTOCOL, "software": "check-daemon"})
        h = daemon.wait_for(lambda m: m.get("type") == "hello", 0.5)
        if h is not None:
            return h
    return None


def run(daemon, d, py, url, shim):
    h = hello_handshake(daemon, 15)
    check("hello once connected to NAOqi", h is not None, "no hello in 15 s")
    if h is None:
        return
    check("hello has exactly the protocol's keys",
          set(h) <= set(["type", "protocol", "software", "capabilities"]) and h["protocol"] == PROTOCOL
          and isinstance(h["software"], str) and isinstance(h.get("capabilities", []), list), repr(h))
    check("hello names NAOqi's version", "NAOqi 2.5" in h["software"], h["software"])
    daemon.drain()
    daemon.pump(2.2)
    msgs = daemon.drain()
    hbs = [(m["seq"], m["ts"]) for m in msgs if m.get("type") == "heartbeat"]
    gaps = [b[1] - a[1] for a, b in zip(hbs, hbs[1:])]
    check("heartbeats every 0.5 s with increasing seq",
          len(hbs) >= 4 and all(b[0] == a[0] + 1 for a, b in zip(hbs, hbs[1:])) and all(0.35 < g < 0.7 for g in gaps),
          "%r gaps %r" % (hbs, gaps))
    check("heartbeats have exactly the protocol's keys",
          all(set(m) == set(["type", "seq", "ts"]) for m in msgs if m.get("type") == "heartbeat"))
    events = [m for m in msgs if m.get("type") == "event"]
    keys = set(m["key"] for m in events)
    person = "PeoplePerception/Person/12345/"
    want = ["FaceDetected", "PeoplePerception/PeopleList", person + "GazeDirection", person + "IsLookingAtRobot",
            person + "LookingAtRobotScore", person + "SmileProperties", person + "HeadAngles",
            person + "IsFaceDetected"]
    check("perception events forwarded", all(k in keys for k in want), sorted(keys))
    check("events have exactly key, value, ts",
          all(set(m) == set(["type", "key", "value", "ts"]) and isinstance(m["ts"], float) for m in events))
    gd = [m["value"] for m in events if m["key"] == person + "GazeDirection"]
    check("GazeDirection is [yaw, pitch] floats", bool(gd) and all(
        isinstance(v, list) and len(v) == 2 and all(isinstance(x, float) for x in v) for v in gd), gd[:2])
    fd = [m["value"] for m in events if m["key"] == "FaceDetected"]
    check("FaceDetected in NAOqi's layout", bool(fd) and len(fd[0]) == 5 and len(fd[0][1]) == 2, fd[:1])
    pl = [m["value"] for m in events if m["key"] == "PeoplePerception/PeopleList"]
    check("PeopleList re-sent about once a second when unchanged (not at every poll)",
          1 <= len(pl) <= 5 and pl[0] == [12345], "%d in 2.2 s" % len(pl))
    lists = [c for c in calls(os.path.join(d, "fake1.calls.jsonl")) if c["method"] == "getListData"]
    check("one getListData per poll, with the person's keys",
          bool(lists) and len(lists[-1]["args"][0]) == 8 and lists[-1]["args"][0][0] == "PeoplePerception/PeopleList",
          lists[-1:] if lists else "none")
    c1 = calls(os.path.join(d, "fake1.calls.jsonl"))
    check("FaceDetected comes from ALFaceDetection, subscribed under the shim's name",
          any(c["service"] == "ALFaceDetection" and c["method"] == "subscribe" and c["args"][:1] == ["sar_shim"]
              for c in c1))

    # Hello from the daemon: answered; another protocol: not.
    daemon.send({"type": "hello", "protocol": PROTOCOL, "software": "check-daemon"})
    check("daemon hello answered with a hello", daemon.wait_for(lambda m: m.get("type") == "hello", 3) is not None)
    daemon.send({"type": "hello", "protocol": 1, "software": "old-daemon"})
    check("hello of another protocol not answered", daemon.wait_for(lambda m: m.get("type") == "hello", 1.2) is None)

    # Bad commands: errors for those with an id, nothing breaks.
    daemon.send_raw([b"garbage"])
    daemon.send_raw([b""])
    daemon.send_raw([b"a", b"b"])
    daemon.send_raw([msgpack.packb([1, 2, 3])])
    daemon.send_raw([b"\x91" * 5000 + b"\xc0"])
    daemon.send_raw([msgpack.packb({"type": "say", "id": 1, "text": "x" * 70000,
                                    "volume": 80, "speed": 100, "pitch": 100}, use_bin_type=True)])
    daemon.send({"id": 60})
    daemon.send({"type": "say", "id": "sixty-one", "text": "x"})
    bad = [
        (70, {"type": "launch_missiles", "id": 70}, "unknown command type"),
        (71, {"type": "say", "id": 71}, "without `text`"),
        (72, {"type": "say", "id": 72, "text": "x", "volume": "loud", "speed": 100,
              "pitch": 100}, "`volume`"),
        (73, {"type": "say", "id": 73, "text": "x", "volume": 80, "speed": 100,
              "pitch": 100, "colour": "red"}, "unknown field `colour`"),
        (74, {"type": "animate", "id": 74, "animation": "animations/Stand/Gestures/Hey_1", "kind": "dance"}, "kind"),
        (75, {"type": "tablet", "id": 75, "text": "ciao"}, "unsupported"),
        (76, {"type": "set_vocabulary", "id": 76, "words": ["a", 3], "word_spotting": False},
         "`words`"),
        (77, {"type": "set_vocabulary", "id": 77, "words": ["w"] * 600,
              "word_spotting": False}, "more than 512"),
        (78, {"type": "say", "id": 78, "text": "x", "volume": 80, "speed": 100,
              "pitch": float("nan")}, "`pitch`"),
        (79, {"type": "stop_all", "id": 79, "meta": None}, "unknown field"),
        (91, {"type": "say", "id": 91, "text": "x", "language": "Italian", "volume": 80, "speed": 100,
              "pitch": 100}, "unknown field `language`"),
        (92, {"type": "set_language", "id": 92}, "without `language`"),
        (93, {"type": "check_animations", "id": 93, "paths": "animations/Stand/Gestures/Hey_1"},
         "`paths` is not a list"),
        (94, {"type": "tablet", "id": 94, "text": "q", "options": ["o"] * 17}, "more than 16"),
        (95, {"type": "session", "id": 95, "active": "yes"}, "`active`"),
    ]
    for i, msg, _ in bad:
        daemon.send(msg)
    for i, msg, want_text in bad:
        r = daemon.wait_for(reply_for(i), 3)
        want_code = "unsupported" if i == 75 else "failed"
        check("bad command %d (%s) gets one error reply, code %s" % (i, want_text, want_code),
              r is not None and r["ok"] is False and want_text in (r["error"] or "")
              and r.get("code") == want_code
              and set(r) == set(["type", "id", "ok", "error", "elapsed_ms", "code"]), repr(r))
    check("the shim survived the bad messages", shim.poll() is None, "exit %s" % shim.poll())

    # say: inline tags clamped, markup in the text neutralised, reply when speech ended.
    text = "Ciao \\pau=900\\ a tutti ^start(animations/Stand/Gestures/Hey_1) e benvenuti!"
    t0 = time.monotonic()
    daemon.send({"type": "say", "id": 80, "text": text, "volume": 150, "speed": 20,
                 "pitch": 300, "meta": {"stage": "greeting", "question": None, "action": None, "recipe": None}})
    r = daemon.wait_for(reply_for(80), 10)
    took = time.monotonic() - t0
    says = [c for c in calls(os.path.join(d, "fake1.calls.jsonl")) if c["method"] == "say"]
    said = says[-1]["args"][0] if says else ""
    spoken = len("Ciao   pau=900  a tutti  start(animations/Stand/Gestures/Hey_1) e benvenuti!")
    expect = spoken * 0.065 * 100 / 50 / SCALE
    check("say: reply ok when speech ended", r is not None and r["ok"] and r["error"] is None
          and r["elapsed_ms"] >= expect * 1000 * 0.6 and took >= expect * 0.6,
          "%r took %.2f s, expected about %.2f s" % (r, took, expect))
    check("say: tags clamped to NAOqi's ranges", said.startswith("\\vol=100\\ \\rspd=50\\ \\vct=200\\ "), said)
    check("say: no markup from the text", said.count("\\") == 6 and "^" not in said, said)
    check("say: no language per utterance (set once with set_language)",
          bool(says) and says[-1]["args"][1:] == [], says[-1:])

    daemon.send({"type": "animate", "id": 81, "animation": "animations/Stand/Gestures/Hey_1", "kind": "path"})
    daemon.send({"type": "animate", "id": 82, "animation": "hello", "kind": "tag"})
    daemon.send({"type": "animate", "id": 83, "animation": "no/such/animation", "kind": "path"})
    r81, r82, r83 = daemon.wait_for(reply_for(81), 5), daemon.wait_for(reply_for(82), 5), daemon.wait_for(reply_for(83), 5)
    check("animate path: run(), reply when it ended", r81 is not None and r81["ok"] and r81["elapsed_ms"] >= 80, repr(r81))
    check("animate tag: runTag()", r82 is not None and r82["ok"], repr(r82))
    check("animate: NAOqi's error text in the reply", r83 is not None and not r83["ok"]
          and "no animation at no/such/animation" in (r83["error"] or "") and "\n" not in r83["error"], repr(r83))
    c1 = calls(os.path.join(d, "fake1.calls.jsonl"))
    check("animate: run and runTag called", any(c["method"] == "run" and c["args"] == ["animations/Stand/Gestures/Hey_1"]
                                                for c in c1) and any(c["method"] == "runTag" for c in c1))

    # A session takes the robot over: Autonomous Life (on, as on a woken
    # Pepper, with its dialog holding the recogniser) disabled, the robot
    # woken, basic awareness on the person; given back after the session.
    f1 = os.path.join(d, "fake1.calls.jsonl")
    n0 = len(calls(f1))
    daemon.send({"type": "session", "id": 99, "active": True})
    r = daemon.wait_for(reply_for(99), 10)
    check("session start ok", r is not None and r["ok"], repr(r))
    took = [(c["service"], c["method"], c["args"]) for c in calls(f1)[n0:]
            if c["service"] in ("ALAutonomousLife", "ALMotion", "ALBasicAwareness") and c["method"] not in
            ("getState", "robotIsWakeUp")]
    check("session start: Autonomous Life disabled, then the resting robot woken",
          took[:2] == [("ALAutonomousLife", "setState", ["disabled"]), ("ALMotion", "wakeUp", [])], took)
    check("session start: basic awareness keeps the head on the person",
          ("ALBasicAwareness", "setEngagementMode", ["FullyEngaged"]) in took
          and ("ALBasicAwareness", "setTrackingMode", ["Head"]) in took
          and ("ALBasicAwareness", "setStimulusDetectionEnabled", ["People", True]) in took
          and ("ALBasicAwareness", "setStimulusDetectionEnabled", ["Sound", False]) in took
          and took[-1:] == [("ALBasicAwareness", "setEnabled", [True])], took)
    n0 = len(calls(f1))
    daemon.send({"type": "session", "id": 102, "active": False})
    r = daemon.wait_for(reply_for(102), 10)
    back = [(c["service"], c["method"], c["args"]) for c in calls(f1)[n0:]
            if c["method"] in ("setState", "setEngagementMode", "setTrackingMode", "setEnabled")]
    check("session end: the robot given back as it was (solitary, life's awareness settings)",
          r is not None and r["ok"] and back == [("ALBasicAwareness", "setEnabled", [False]),
                                                 ("ALBasicAwareness", "setEngagementMode", ["Unengaged"]),
                                                 ("ALBasicAwareness", "setTrackingMode", ["BodyRotation"]),
                                                 ("ALAutonomousLife", "setState", ["solitary"])],
          "%r %r" % (r, back))
    daemon.send({"type": "session", "id": 103, "active": True})
    daemon.wait_for(reply_for(103), 10)
    # Language, once: TTS and recogniser (paused around it); a say sent
    # right behind it runs after it.
    n0 = len(calls(os.path.join(d, "fake1.calls.jsonl")))
    daemon.send({"type": "set_language", "id": 100, "language": "Italian"})
    daemon.send({"type": "say", "id": 96, "text": "Ciao.", "volume": 80, "speed": 100, "pitch": 100})
    r = daemon.wait_for(reply_for(100), 5)
    check("set_language ok", r is not None and r["ok"], repr(r))
    daemon.wait_for(reply_for(96), 5)
    c1 = calls(os.path.join(d, "fake1.calls.jsonl"))[n0:]
    seq = [(c["service"], c["method"], c["args"]) for c in c1
           if c["method"] in ("setLanguage", "pause", "say")]
    check("set_language: TTS and recogniser set, paused around it, before the next say",
          seq == [("ALTextToSpeech", "setLanguage", ["Italian"]), ("ALSpeechRecognition", "pause", [True]),
                  ("ALSpeechRecognition", "setLanguage", ["Italian"]), ("ALSpeechRecognition", "pause", [False]),
                  ("ALTextToSpeech", "say", ["\\vol=80\\ \\rspd=100\\ \\vct=100\\ Ciao."])], seq)
    n0 = len(calls(os.path.join(d, "fake1.calls.jsonl")))
    daemon.send({"type": "set_language", "id": 85, "language": "Klingon"})
    r = daemon.wait_for(reply_for(85), 5)
    check("set_language: NAOqi's refusal reported", r is not None and not r["ok"]
          and "setLanguage" in (r["error"] or "") and "Klingon" in r["error"] and r.get("code") == "failed",
          repr(r))
    seq = [(c["method"], c["args"]) for c in calls(os.path.join(d, "fake1.calls.jsonl"))[n0:]
           if c["service"] == "ALSpeechRecognition"]
    check("set_language: the engine is resumed after an error", seq[-1:] == [("pause", [False])], seq)
    daemon.send({"type": "set_language", "id": 97, "language": "Italian"})
    daemon.wait_for(reply_for(97), 5)
    # Vocabulary: pause, setVocabulary, resume (no language switch).
    n0 = len(calls(os.path.join(d, "fake1.calls.jsonl")))
    daemon.send({"type": "set_vocabulary", "id": 84, "words": ["sì", "no"], "word_spotting": True})
    r = daemon.wait_for(reply_for(84), 5)
    check("set_vocabulary ok", r is not None and r["ok"], repr(r))
    seq = [(c["method"], c["args"]) for c in calls(os.path.join(d, "fake1.calls.jsonl"))[n0:]
           if c["service"] == "ALSpeechRecognition"]
    check("set_vocabulary: pause(True), setVocabulary, pause(False)",
          seq == [("pause", [True]), ("setVocabulary", [["sì", "no"], True]), ("pause", [False])], seq)
    # Animations: the ones ALBehaviorManager does not have.
    paths = ["animations/Stand/Gestures/Hey_1", "animations/Stand/Gestures/ShowTablet_1",
             "animations/Stand/BodyTalk/Pepper/BodyTalk_1", "animations/Stand/BodyTalk/Speaking/BodyTalk_1"]
    daemon.send({"type": "check_animations", "id": 98, "paths": paths})
    r = daemon.wait_for(reply_for(98), 5)
    check("check_animations: ok with the missing paths", r is not None and r["ok"]
          and r.get("missing") == ["animations/Stand/Gestures/ShowTablet_1",
                                   "animations/Stand/BodyTalk/Pepper/BodyTalk_1"], repr(r))
    asked = [c["args"][0] for c in calls(os.path.join(d, "fake1.calls.jsonl"))
             if c["method"] == "isBehaviorInstalled"]
    check("check_animations: isBehaviorInstalled for each path", asked[-4:] == paths, asked)
    # A question: the person answers, the shim forwards WordRecognized.
    daemon.send({"type": "say", "id": 87, "text": "Cominciamo?", "volume": 80,
                 "speed": 100, "pitch": 100})
    daemon.wait_for(reply_for(87), 5)

    w = daemon.wait_for(lambda m: m.get("type") == "event" and m.get("key") == "WordRecognized", 5)
    check("WordRecognized forwarded as [phrase, confidence]", w is not None and w["value"][0] == "<...> sì <...>"
          and isinstance(w["value"][1], float), repr(w))

    # stop_all cuts the speech.
    long_text = "Questa frase è molto lunga e viene interrotta. " * 8
    t0 = time.monotonic()
    daemon.send({"type": "say", "id": 88, "text": long_text, "volume": 80,
                 "speed": 100, "pitch": 100})
    daemon.send({"type": "animate", "id": 89, "animation": "animations/Stand/Gestures/Explain_1", "kind": "path"})
    time.sleep(0.3)
    daemon.send({"type": "stop_all", "id": 90})
    r90 = daemon.wait_for(reply_for(90), 5)
    r88 = daemon.wait_for(reply_for(88), 5)
    r89 = daemon.wait_for(reply_for(89), 5)
    full = len(long_text) * 0.065 / SCALE
    check("stop_all: reply ok", r90 is not None and r90["ok"], repr(r90))
    check("stop_all: the utterance ends early, with its reply",
          r88 is not None and r88["elapsed_ms"] < full * 1000 * 0.7, "%r (full %.2f s)" % (r88, full))
    check("stop_all: the animation gets its one reply", r89 is not None, repr(r89))
    check("stop_all: ALTextToSpeech.stopAll called",
          any(c["method"] == "stopAll" for c in calls(os.path.join(d, "fake1.calls.jsonl"))))

    # Caregiver events, and values that must not be sent.
    import qi  # the check's own client of the fake Pepper
    s = qi.Session()
    s.connect(url)
    mem = s.service("ALMemory")
    mem.raiseEvent("SarAdapt/Personality", "introvert")
    mem.raiseEvent("SarAdapt/Profile", float("nan"))
    mem.raiseEvent("SarAdapt/Profile", "mci")
    mem.raiseEvent("SarAdapt/Participant", "P07")
    mem.raiseEvent("SarAdapt/Condition", "rule")
    mem.raiseEvent("SarAdapt/Start", 1)
    mem.raiseEvent("SarAdapt/ParticipantSettings", '{"id": "P08", "profile": "mci"}')
    mem.raiseEvent("SarAdapt/Pause", "pause")
    mem.raiseEvent("SarAdapt/Stop", "stop")
    e6 = daemon.wait_for(lambda m: m.get("key") == "SarAdapt/ParticipantSettings", 3)
    e7 = daemon.wait_for(lambda m: m.get("key") == "SarAdapt/Pause", 3)
    e8 = daemon.wait_for(lambda m: m.get("key") == "SarAdapt/Stop", 3)
    check("SarAdapt/ParticipantSettings, Pause and Stop forwarded",
          e6 is not None and json.loads(e6["value"]) == {"id": "P08", "profile": "mci"}
          and e7 is not None and e7["value"] == "pause" and e8 is not None and e8["value"] == "stop",
          repr((e6, e7, e8)))
    e4 = daemon.wait_for(lambda m: m.get("key") == "SarAdapt/Participant", 3)
    e5 = daemon.wait_for(lambda m: m.get("key") == "SarAdapt/Condition", 3)
    check("SarAdapt/Participant forwarded", e4 is not None and e4["value"] == "P07", repr(e4))
    check("SarAdapt/Condition forwarded", e5 is not None and e5["value"] == "rule", repr(e5))
    e1 = daemon.wait_for(lambda m: m.get("key") == "SarAdapt/Personality", 3)
    e2 = daemon.wait_for(lambda m: m.get("key") == "SarAdapt/Profile", 3)
    e3 = daemon.wait_for(lambda m: m.get("key") == "SarAdapt/Start", 3)
    check("SarAdapt/Personality forwarded", e1 is not None and e1["value"] == "introvert", repr(e1))
    check("a NaN value is skipped, the next one sent", e2 is not None and e2["value"] == "mci", repr(e2))
    check("SarAdapt/Start forwarded", e3 is not None and e3["value"] == 1, repr(e3))

    # A person who turns away: ALMemory keeps their last gaze and smile
    # values, and the shim must not re-send those as fresh.
    live = ("GazeDirection", "IsLookingAtRobot", "LookingAtRobotScore", "HeadAngles", "SmileProperties")
    mem.raiseEvent("FakePepper/Person", "away")
    e = daemon.wait_for(lambda m: m.get("key") == person + "IsFaceDetected" and m.get("value") is False, 3)
    check("turned away: IsFaceDetected false forwarded", e is not None, repr(e))
    daemon.drain()
    daemon.pump(1.5)
    kept = [m["key"] for m in daemon.drain() if m.get("type") == "event"
            and m["key"].startswith(person) and m["key"].rsplit("/", 1)[1] in live]
    check("turned away: the values ALMemory kept are not re-sent", not kept, "%d re-sent: %s" % (len(kept), kept[:5]))
    check("turned away: the fake's ALMemory still holds the last values",
          mem.getData(person + "GazeDirection") is not None)
    mem.raiseEvent("FakePepper/Person", "back")
    e = daemon.wait_for(lambda m: m.get("key") == person + "GazeDirection", 3)
    check("back: fresh values forwarded again", e is not None, repr(e))
    s.close()

    # Exactly one reply per command id so far.
    ids = {}
    for line in open(os.path.join(d, "shim.log"), encoding="utf-8"):
        if " reply " in line:
            i = line.split(" reply ", 1)[1].split()[0]
            ids[i] = ids.get(i, 0) + 1
    dup = [i for i, n in ids.items() if n != 1]
    check("exactly one reply per command", not dup, dup)


if __name__ == "__main__":
    sys.exit(main())
