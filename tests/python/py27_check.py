#!/usr/bin/env python3
"""The shim under a real Python 2.7 (as on NAOqi 2.5), with pyzmq and
msgpack for 2.7 and the stub `qi` of py2stub/ (NAOqi 2.5's byte strings).

    python3 py27_check.py --dir TMPDIR --python2 /path/to/python2.7 --site DIR

Plays the daemon (see shim_protocol_check.py) and checks that everything
the shim sends is well-typed MessagePack (str, never bin), that NAOqi gets
native UTF-8 strings, and that commands, events, errors and SIGTERM behave
as under Python 3. Prints `N passed, M failed`; exits 1 if any failed.
"""

import argparse
import json
import os
import subprocess
import sys
import time

import msgpack

sys.dont_write_bytecode = True  # no __pycache__ in the source tree
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from shim_protocol_check import Daemon, check, failed, hello_handshake, passed, reply_for, sigterm, SHIM  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def no_bytes(v):
    if isinstance(v, bytes):
        return False
    if isinstance(v, (list, tuple)):
        return all(no_bytes(x) for x in v)
    if isinstance(v, dict):
        return all(no_bytes(k) and no_bytes(x) for k, x in v.items())
    return True


def stub_calls(path):
    out = []
    if os.path.exists(path):
        for line in open(path, encoding="utf-8"):
            try:
                out.append(json.loads(line))
            except ValueError:
                pass
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", required=True)
    ap.add_argument("--python2", required=True)
    ap.add_argument("--site", required=True, help="where pyzmq and msgpack for 2.7 are installed")
    opts = ap.parse_args()
    d = opts.dir
    os.makedirs(d, exist_ok=True)
    log_path = os.path.join(d, "stub_qi.jsonl")
    daemon = Daemon(d)
    env = dict(os.environ)
    env.pop("PYTHONHOME", None)
    env.update({
        "PYTHONPATH": os.pathsep.join([opts.site, os.path.join(HERE, "py2stub")]),
        "STUB_QI_LOG": log_path,
        "SAR_NAOQI_USER": "nao",
        "SAR_NAOQI_PASSWORD": "secret",
    })
    shim = subprocess.Popen([opts.python2, SHIM, "--qi-url", "tcp://stub:9559",
                             "--events", "ipc://%s/events.sock" % d, "--commands", "ipc://%s/commands.sock" % d,
                             "--log-level", "debug"],
                            stdout=open(os.path.join(d, "shim.log"), "w"), stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=env)
    try:
        run(daemon, shim, log_path)
        rc = sigterm(shim)
        check("py2.7: SIGTERM, exit 0", rc == 0, "exit %s" % rc)
        calls = stub_calls(log_path)
        uns = set(c["service"] for c in calls if c["method"] == "unsubscribe")
        check("py2.7: unsubscribed on SIGTERM", uns == set(["ALPeoplePerception", "ALGazeAnalysis",
                                                            "ALFaceCharacteristics", "ALFaceDetection",
                                                            "ALSpeechRecognition"]),
              sorted(uns))
        daemon.pump(0.5)
        counts = {}
        for m in replies_seen + [x[2] for x in daemon.inbox]:
            if m.get("type") == "reply":
                counts[m["id"]] = counts.get(m["id"], 0) + 1
        check("py2.7: exactly one reply per command, SIGTERM included",
              counts and all(n == 1 for n in counts.values()), counts)
        check("py2.7: NAOqi names and arguments passed as native str",
              all(all(t == "str" for t in flat(c["types"])) for c in calls if c["service"] != "Session"
                  and c["method"] in ("subscribe", "unsubscribe", "subscriber", "say", "run", "runTag",
                                      "setLanguage", "setVocabulary", "isBehaviorInstalled")),
              [c for c in calls if any(t == "unicode" for t in flat(c["types"]))][:3])
        bad_subscribe(daemon, opts, env, d)
        preflight(opts, env, d)
    finally:
        if shim.poll() is None:
            shim.kill()
            shim.wait()
        daemon.close()
    print("%d passed, %d failed" % (len(passed), len(failed)))
    return 1 if failed else 0


def preflight(opts, env, d):
    """--preflight under Python 2.7: one JSON line per check."""
    out = subprocess.check_output([opts.python2, SHIM, "--preflight", "--qi-url", "tcp://stub:9559",
                                   "--preflight-animation", "animations/Stand/Gestures/Hey_1",
                                   "--preflight-animation", "animations/Stand/Gestures/Gone_1"],
                                  env=dict(env, STUB_QI_LOG=os.path.join(d, "stub_qi3.jsonl")),
                                  stderr=open(os.path.join(d, "preflight.log"), "w"))
    lines = [json.loads(l) for l in out.decode("utf-8").splitlines() if l.strip()]
    by = dict((l["check"], l) for l in lines)
    check("py2.7: --preflight prints its checks as JSON lines",
          by.get("python", {}).get("detail", "").startswith("Python 2.7")
          and by.get("naoqi", {}).get("status") == "ok" and "py2 stub" in by["naoqi"]["detail"]
          and by.get("tts_languages", {}).get("status") == "ok"
          and by.get("animations", {}).get("status") == "warn" and "Gone_1" in by["animations"]["detail"],
          lines)


def bad_subscribe(daemon, opts, env, d):
    """A subscription failing with a non-ASCII error must not keep the shim
    from connecting (it would retry for ever)."""
    env = dict(env, STUB_QI_BAD_SUBSCRIBE="1", STUB_QI_LOG=os.path.join(d, "stub_qi2.jsonl"))
    log = os.path.join(d, "shim2.log")
    shim = subprocess.Popen([opts.python2, SHIM, "--qi-url", "tcp://stub:9559",
                             "--events", "ipc://%s/events.sock" % d, "--commands", "ipc://%s/commands.sock" % d],
                            stdout=open(log, "w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
    try:
        daemon.drain()
        h = hello_handshake(daemon, 15)
        text = open(log, "rb").read().decode("utf-8", "replace")
        check("py2.7: connected although a subscription failed with a non-ASCII error",
              h is not None and u"ALFaceCharacteristics.subscribe" in text and u"gi\u00e0" in text,
              text[-600:])
        rc = sigterm(shim)
        check("py2.7: that shim exits 0 on SIGTERM", rc == 0, "exit %s" % rc)
    finally:
        if shim.poll() is None:
            shim.kill()
            shim.wait()


def flat(t):
    if isinstance(t, list):
        out = []
        for x in t:
            out.extend(flat(x))
        return out
    return [t] if t not in ("bool", "int", "float", "NoneType") else []


replies_seen = []


def run(daemon, shim, log_path):
    h = hello_handshake(daemon, 15)
    check("py2.7: hello after connecting, naming NAOqi and Python 2.7",
          h is not None and "Python 2.7" in h["software"] and "py2 stub" in h["software"], repr(h))
    daemon.drain()
    daemon.pump(1.6)
    msgs = [m[2] for m in daemon.inbox]
    raw = [m[1] for m in daemon.inbox]
    daemon.inbox = []
    check("py2.7: every message is a map of str keys and str values (no bin)",
          bool(msgs) and all(no_bytes(msgpack.unpackb(b, raw=False)) for b in raw), msgs[:2])
    hbs = [m for m in msgs if m.get("type") == "heartbeat"]
    check("py2.7: heartbeats", len(hbs) >= 2 and all(isinstance(m["ts"], float) for m in hbs), hbs)
    keys = set(m["key"] for m in msgs if m.get("type") == "event")
    want = ["FaceDetected", "PeoplePerception/PeopleList", "PeoplePerception/Person/12345/GazeDirection",
            "PeoplePerception/Person/12345/SmileProperties"]
    check("py2.7: perception events", all(k in keys for k in want), sorted(keys))

    daemon.send({"type": "set_language", "id": 10, "language": "Italian"})
    r = daemon.wait_for(reply_for(10), 5)
    check("py2.7: set_language ok", r is not None and r["ok"], repr(r))
    daemon.send({"type": "set_vocabulary", "id": 1, "words": ["sì", "no"], "word_spotting": False})
    r = daemon.wait_for(reply_for(1), 5)
    check("py2.7: set_vocabulary ok", r is not None and r["ok"], repr(r))
    w = daemon.wait_for(lambda m: m.get("key") == "WordRecognized", 5)
    check("py2.7: WordRecognized with UTF-8 text as str", w is not None and w["value"] == ["sì", 0.8], repr(w))
    text = "Il caffè è pronto! Più zucchero?"
    daemon.send({"type": "say", "id": 2, "text": text, "volume": 90, "speed": 120,
                 "pitch": 125, "meta": {"stage": "question", "question": 0, "action": None, "recipe": "tiramisu"}})
    r = daemon.wait_for(reply_for(2), 5)
    check("py2.7: say ok", r is not None and r["ok"] and r["elapsed_ms"] > 50, repr(r))
    says = [c for c in stub_calls(log_path) if c["method"] == "say"]
    check("py2.7: say text tagged, as native str", bool(says) and says[-1]["args"][0] == "\\vol=90\\ \\rspd=120\\ \\vct=125\\ " + text
          and says[-1]["types"] == ["str"], says[-1:])
    daemon.send({"type": "animate", "id": 3, "animation": "animations/Stand/Gestures/Hey_1", "kind": "path"})
    daemon.send({"type": "animate", "id": 4, "animation": "hello", "kind": "tag"})
    r3, r4 = daemon.wait_for(reply_for(3), 5), daemon.wait_for(reply_for(4), 5)
    check("py2.7: animations", r3 is not None and r3["ok"] and r4 is not None and r4["ok"], "%r %r" % (r3, r4))
    daemon.send({"type": "set_language", "id": 5, "language": "Klingon"})
    r = daemon.wait_for(reply_for(5), 5)
    check("py2.7: NAOqi's error in the reply", r is not None and not r["ok"] and "Klingon" in (r["error"] or ""), repr(r))
    daemon.send({"type": "tablet", "id": 6, "text": "x"})
    r = daemon.wait_for(reply_for(6), 5)
    check("py2.7: tablet unsupported", r is not None and r["error"] == "unsupported"
          and r.get("code") == "unsupported", repr(r))
    daemon.send({"type": "check_animations", "id": 11,
                 "paths": ["animations/Stand/Gestures/Hey_1", "animations/Stand/Gestures/Ciao_99"]})
    r = daemon.wait_for(reply_for(11), 5)
    check("py2.7: check_animations", r is not None and r["ok"]
          and r.get("missing") == ["animations/Stand/Gestures/Ciao_99"], repr(r))
    daemon.send({"type": "say", "id": 7})
    daemon.send_raw([b"\xc1garbage"])
    r = daemon.wait_for(reply_for(7), 5)
    check("py2.7: bad command answered", r is not None and not r["ok"] and "without `text`" in r["error"], repr(r))
    daemon.send({"type": "say", "id": 8, "text": "una frase lunga " * 30, "volume": 80,
                 "speed": 100, "pitch": 100})
    time.sleep(0.2)
    daemon.send({"type": "stop_all", "id": 9})
    r9, r8 = daemon.wait_for(reply_for(9), 5), daemon.wait_for(reply_for(8), 5)
    check("py2.7: stop_all cuts the utterance", r9 is not None and r9["ok"] and r8 is not None
          and r8["elapsed_ms"] < 1500, "%r %r" % (r9, r8))
    # NAOqi's error texts with non-ASCII bytes (some not UTF-8).
    n0 = len(stub_calls(log_path))
    daemon.send({"type": "set_vocabulary", "id": 20, "words": ["guasto", "sì"], "word_spotting": False})
    r = daemon.wait_for(reply_for(20), 5)
    check("py2.7: a non-ASCII NAOqi error in the reply, as UTF-8 text",
          r is not None and not r["ok"] and u"gi\u00e0 caricata" in (r["error"] or u"")
          and u"\ufffd" in r["error"], repr(r))
    seq = [c["method"] for c in stub_calls(log_path)[n0:] if c["service"] == "ALSpeechRecognition"]
    check("py2.7: the recogniser resumed after a non-ASCII error (not left deaf)",
          seq[-1:] == ["pause"] and [c["args"] for c in stub_calls(log_path)[n0:]
                                     if c["method"] == "pause"][-1:] == [[False]], seq)
    daemon.send({"type": "animate", "id": 21, "animation": "animations/Stand/Gestures/Guasto_1", "kind": "path"})
    r = daemon.wait_for(reply_for(21), 5)
    replies_seen.append(r or {})
    check("py2.7: a command failing at once with a non-ASCII error gets its reply",
          r is not None and not r["ok"] and u"caricata" in (r["error"] or u""), repr(r))
    daemon.send({"type": "say", "id": 22, "text": "x", "volume": 80, "speed": 100, "pitch": 100,
                 u"colore\u00e8": 1})
    r = daemon.wait_for(reply_for(22), 5)
    replies_seen.append(r or {})
    check("py2.7: a bad command naming a non-ASCII field is answered", r is not None and not r["ok"]
          and u"colore\u00e8" in (r["error"] or u""), repr(r))
    calls = stub_calls(log_path)
    auth = [c for c in calls if c["method"] == "setClientAuthenticatorFactory"]
    check("py2.7: authenticator from the environment", bool(auth) and auth[0]["args"] == ["nao", "secret"], auth)
    check("py2.7: the shim is running", shim.poll() is None, "exit %s" % shim.poll())


if __name__ == "__main__":
    sys.exit(main())
