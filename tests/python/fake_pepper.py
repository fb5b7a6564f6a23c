#!/usr/bin/env python3
"""A fake Pepper on a real libqi session, for the shim's end-to-end tests.

    python3 fake_pepper.py [--listen tcp://127.0.0.1:0] [--seed N]
        [--time-scale S] [--calls calls.jsonl] [--truth truth.jsonl]
        [--recipes DIR] [--p-right 0.7] [--min-answer-delay 0.8]
        [--tablet] [--no-person]

It listens with `qi.Session().listenStandalone(URL)` (port 0: any free
port; give the same URL again to restart on the same port) and registers
NAOqi-like services:

- ALMemory: getData (raises for a missing key, as NAOqi), getListData
  (None for a missing key), insertData, raiseEvent, subscriber(key)
  (an object whose `signal` is a qi.Signal; raiseEvent fires it),
  getDataList.
- ALTextToSpeech: say(text[, language]) takes 65 ms per spoken character
  at \\rspd=100 (tags parsed), divided by the time scale, one utterance at
  a time; stopAll() cuts the one being said and drops the queued ones;
  getLanguage, setLanguage.
- ALAnimationPlayer: run(path), runTag(tag): 1 to 2 s (scaled, from the
  name's hash); run() of a path that is not installed raises, as NAOqi does.
- ALBehaviorManager: isBehaviorInstalled(name), getInstalledBehaviors():
  the installed behaviours are pepper_behaviors.txt (public evidence of
  Pepper's animation library, see its header) less every --uninstall PATH.
- ALSpeechRecognition: setLanguage (Italian, English, French, ...),
  getLanguage, getAvailableLanguages, setVocabulary(words, wordSpotting)
  which RAISES while the engine runs (subscribed and not paused), as NAOqi
  refuses it; pause(bool), subscribe(name), unsubscribe(name) (raises for
  an unknown name). The recogniser's grammar failure of real robots:
  with --grammar-bug N every N-th setVocabulary raises "NuanceContext::
  addContext: A grammar named "modifiable_grammar" already exists", and so
  does every later one until the language is switched away and back (not
  even then with --grammar-stuck); with --stale-subscription NAME the
  recogniser and the extractors start with NAME subscribed, as left by a
  client that died, and setVocabulary fails the same way until NAME is
  unsubscribed.
- ALPeoplePerception, ALGazeAnalysis, ALFaceCharacteristics, ALFaceDetection:
  subscribe and unsubscribe per name (getSubscribersInfo). As on NAOqi, an
  extractor updates its ALMemory keys and raises its events only while it
  has a subscriber (the person checks World.running); keys it stopped
  updating keep their last values.
- ALAutonomousLife (--life: solitary by default, as a woken Pepper):
  getState, setState (disabled, solitary, safeguard; "interactive" is
  refused, NAOqi enters it only by focusing an activity). Disabled puts the
  robot to rest (ALMotion.robotIsWakeUp false) and turns basic awareness
  off; solitary or interactive wakes it, turns awareness on with life's
  settings (Unengaged, BodyRotation, every stimulus) and runs ALDialog.
- ALDialog, running while life is on, competes for the recogniser as on a
  woken Pepper: it holds its "modifiable_grammar" (setVocabulary raises the
  NuanceContext error) and takes what the person says (no WordRecognized
  for us; the dialog answers instead: a `dialog_said` note in the log).
- ALMotion: wakeUp, rest, robotIsWakeUp. ALBasicAwareness: setEnabled,
  isEnabled, startAwareness, stopAwareness, isAwarenessRunning,
  set/getEngagementMode, set/getTrackingMode,
  set/isStimulusDetectionEnabled.
- ALSystem: systemVersion(). ALTabletService only with --tablet:
  showWebview([url]) (the URL shown is kept), hideWebview, loadUrl,
  showImage, executeJS.

Every remote call is recorded (time, service, method, args) and written at
once to --calls as JSON Lines, so a killed fake leaves its log. The first
line on stdout is the URL it listens on (libqi's own log lines go to
stderr). A simulated person (person.py) drives ALMemory: see there.
SIGTERM/SIGINT: stop and exit 0.
"""

import argparse
import json
import os
import re
import signal
import sys
import threading
import time
import zlib

# libqi logs to stdout: keep stdout for the URL alone.
_stdout = os.fdopen(os.dup(1), "w")
os.dup2(2, 1)

import qi  # noqa: E402

sys.dont_write_bytecode = True  # no __pycache__ in the source tree
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import person as person_mod  # noqa: E402

SAY_MS_PER_CHAR = 65.0
# The languages installed (--languages takes some away).
LANGUAGES = ["Italian", "English", "French", "German", "Spanish", "Japanese"]
TAG = re.compile(r"\\([a-z]+)=([0-9]+)\\")


HERE = os.path.dirname(os.path.abspath(__file__))


def read_behaviors(path):
    with open(path, encoding="utf-8") as fh:
        return [l.strip() for l in fh if l.strip() and not l.startswith("#")]


def spoken_text(text):
    """The text without inline tags (\\vol=80\\)."""
    out, in_tag = [], False
    for ch in text:
        if ch == "\\":
            in_tag = not in_tag
        elif not in_tag:
            out.append(ch)
    return " ".join("".join(out).split())


def tags(text):
    return {k: int(v) for k, v in TAG.findall(text)}


def jsonable(v):
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return repr(v)


class CallLog:
    def __init__(self, path):
        self.lock = threading.Lock()
        self.fh = open(path, "a", encoding="utf-8") if path else None
        self.calls = []

    def record(self, service, method, args, **extra):
        rec = {"t": time.time(), "service": service, "method": method, "args": jsonable(list(args))}
        rec.update(extra)
        with self.lock:
            self.calls.append(rec)
            if self.fh:
                self.fh.write(json.dumps(rec, ensure_ascii=False) + "\n")
                self.fh.flush()
        return rec

    def note(self, what, **fields):
        """A line that is not a remote call (the person's doings)."""
        return self.record("fake", what, [], **fields)


class World:
    """ALMemory's data and signals, shared by the services and the person."""

    def __init__(self):
        self.lock = threading.Lock()
        self.data = {}
        self.subs = {}
        self.extractors = {}

    def running(self, extractor):
        """Whether an extractor has a subscriber (and so does its work)."""
        e = self.extractors.get(extractor)
        return e is not None and e.running()

    def subscriber(self, key):
        with self.lock:
            s = self.subs.get(key)
            if s is None:
                s = Subscriber()
                self.subs[key] = s
            return s

    def insert(self, key, value):
        with self.lock:
            self.data[key] = value

    def raise_event(self, key, value):
        with self.lock:
            self.data[key] = value
            s = self.subs.get(key)
        if s is not None:
            s.signal(value)

    def get(self, key, default=None):
        with self.lock:
            return self.data.get(key, default)

    def has(self, key):
        with self.lock:
            return key in self.data


class Subscriber:
    def __init__(self):
        self.signal = qi.Signal()


class ALMemory:
    def __init__(self, world, log):
        self._w = world
        self._log = log

    def getData(self, key, *rest):
        self._log.record("ALMemory", "getData", [key])
        if not self._w.has(key):
            raise RuntimeError("ALMemory::getData: key %s not found" % key)
        return self._w.get(key)

    def getListData(self, keys):
        self._log.record("ALMemory", "getListData", [keys])
        return [self._w.get(k) for k in keys]

    def getDataList(self, prefix):
        self._log.record("ALMemory", "getDataList", [prefix])
        with self._w.lock:
            return sorted(k for k in self._w.data if prefix in k)

    def insertData(self, key, value):
        self._log.record("ALMemory", "insertData", [key, value])
        self._w.insert(key, value)

    def raiseEvent(self, key, value):
        self._log.record("ALMemory", "raiseEvent", [key, value])
        self._w.raise_event(key, value)

    def subscriber(self, key):
        self._log.record("ALMemory", "subscriber", [key])
        return self._w.subscriber(key)


@qi.multiThreaded()
class ALTextToSpeech:
    def __init__(self, log, scale, hooks):
        self._log = log
        self._scale = scale
        self._hooks = hooks
        self._speaking = threading.Lock()
        self._lock = threading.Lock()
        self._waiting = set()
        self._language = "English"

    def say(self, *args):
        if not args or len(args) > 2 or not all(isinstance(a, str) for a in args):
            raise RuntimeError("ALTextToSpeech::say: expected (text) or (text, language)")
        text = args[0]
        language = args[1] if len(args) == 2 else self._language
        if language not in LANGUAGES:
            raise RuntimeError("ALTextToSpeech::say: language %s is not installed" % language)
        rec = self._log.record("ALTextToSpeech", "say", args)
        stop = threading.Event()
        with self._lock:
            self._waiting.add(stop)
        try:
            with self._speaking:
                if stop.is_set():
                    self._log.note("say_dropped", call_t=rec["t"])
                    return None
                speed = max(50, min(400, tags(text).get("rspd", 100)))
                d = len(spoken_text(text)) * SAY_MS_PER_CHAR / 1000.0 * 100.0 / speed / self._scale
                self._hooks.say_started(text)
                cut = stop.wait(d)
                self._log.note("say_done", call_t=rec["t"], cut=bool(cut), seconds=d)
                if not cut:
                    self._hooks.say_ended(text)
        finally:
            with self._lock:
                self._waiting.discard(stop)
        return None

    def stopAll(self):
        self._log.record("ALTextToSpeech", "stopAll", [])
        with self._lock:
            for e in self._waiting:
                e.set()

    def setLanguage(self, language):
        self._log.record("ALTextToSpeech", "setLanguage", [language])
        if language not in LANGUAGES:
            raise RuntimeError("ALTextToSpeech::setLanguage: language %s is not installed" % language)
        self._language = language

    def getLanguage(self):
        return self._language

    def getAvailableLanguages(self):
        self._log.record("ALTextToSpeech", "getAvailableLanguages", [])
        return list(LANGUAGES)


@qi.multiThreaded()
class ALAnimationPlayer:
    def __init__(self, log, scale, installed):
        self._log = log
        self._scale = scale
        self._installed = installed

    def _play(self, method, name):
        if not isinstance(name, str) or not name:
            raise RuntimeError("ALAnimationPlayer::%s: bad animation name" % method)
        rec = self._log.record("ALAnimationPlayer", method, [name])
        if method == "run" and name not in self._installed:
            raise RuntimeError("ALAnimationPlayer::run: no animation at %s" % name)
        d = (1.0 + (zlib.crc32(name.encode()) % 1000) / 1000.0) / self._scale
        time.sleep(d)
        self._log.note("animation_done", call_t=rec["t"], seconds=d)

    def run(self, name):
        self._play("run", name)

    def runTag(self, tag):
        self._play("runTag", tag)


GRAMMAR_ERROR = 'A grammar named "modifiable_grammar" already exists.'


class ALSpeechRecognition:
    def __init__(self, log, hooks, grammar_bug=0, grammar_stuck=False, stale=None, dialog=None):
        self._log = log
        self._hooks = hooks
        self._dialog = dialog
        self._lock = threading.Lock()
        self.subscribers = set([stale]) if stale else set()
        self.stale = set([stale]) if stale else set()
        self.paused = False
        self.language = "English"
        self.vocabulary = []
        self.word_spotting = False
        self.grammar_bug = grammar_bug
        self.grammar_stuck = grammar_stuck
        self.vocabulary_calls = 0
        self.stuck = False

    def _running(self):
        return bool(self.subscribers) and not self.paused

    def running(self):
        with self._lock:
            return self._running()

    def subscribe(self, name, *rest):
        self._log.record("ALSpeechRecognition", "subscribe", [name] + list(rest))
        with self._lock:
            self.subscribers.add(name)

    def unsubscribe(self, name):
        self._log.record("ALSpeechRecognition", "unsubscribe", [name])
        with self._lock:
            if name not in self.subscribers:
                raise RuntimeError("ALSpeechRecognition::unsubscribe: no subscriber named %s" % name)
            self.subscribers.discard(name)
            self.stale.discard(name)

    def pause(self, paused):
        self._log.record("ALSpeechRecognition", "pause", [paused])
        with self._lock:
            self.paused = bool(paused)

    def setLanguage(self, language):
        self._log.record("ALSpeechRecognition", "setLanguage", [language])
        with self._lock:
            if self._running():
                raise RuntimeError("ALSpeechRecognition::setLanguage: the engine is running; pause it first")
            if language not in LANGUAGES:
                raise RuntimeError("ALSpeechRecognition::setLanguage: language %s is not installed" % language)
            if language != self.language and not self.grammar_stuck:
                self.stuck = False  # a language switch reloads the grammars
            self.language = language

    def getLanguage(self):
        self._log.record("ALSpeechRecognition", "getLanguage", [])
        return self.language

    def getAvailableLanguages(self):
        self._log.record("ALSpeechRecognition", "getAvailableLanguages", [])
        return list(LANGUAGES)

    def setVocabulary(self, words, word_spotting):
        self._log.record("ALSpeechRecognition", "setVocabulary", [words, word_spotting])
        with self._lock:
            if self._running():
                raise RuntimeError("ALSpeechRecognition::setVocabulary: the speech recognition engine is "
                                   "running: pause it or unsubscribe first")
            if not isinstance(words, list) or not all(isinstance(w, str) for w in words):
                raise RuntimeError("ALSpeechRecognition::setVocabulary: words must be a list of strings")
            self.vocabulary_calls += 1
            if self.grammar_bug and self.vocabulary_calls % self.grammar_bug == 0:
                self.stuck = True
            if self.stuck or self.stale or (self._dialog is not None and self._dialog.running()):
                raise RuntimeError("ALSpeechRecognition::setVocabulary\n\tNuanceContext::addContext\n\t"
                                   + GRAMMAR_ERROR)
            self.vocabulary = list(words)
            self.word_spotting = bool(word_spotting)
        self._hooks.vocabulary(list(words), bool(word_spotting), self.language)


class ALBehaviorManager:
    def __init__(self, log, installed):
        self._log = log
        self._installed = installed

    def isBehaviorInstalled(self, name):
        self._log.record("ALBehaviorManager", "isBehaviorInstalled", [name])
        return name in self._installed

    def getInstalledBehaviors(self):
        self._log.record("ALBehaviorManager", "getInstalledBehaviors", [])
        return sorted(self._installed)


class Extractor:
    def __init__(self, name, log, world, stale=None):
        self._name = name
        self._log = log
        self._lock = threading.Lock()
        self._subs = set([stale]) if stale else set()
        world.extractors[name] = self

    def running(self):
        with self._lock:
            return bool(self._subs)

    def subscribe(self, name, *rest):
        self._log.record(self._name, "subscribe", [name] + list(rest))
        with self._lock:
            self._subs.add(name)

    def unsubscribe(self, name):
        self._log.record(self._name, "unsubscribe", [name])
        with self._lock:
            if name not in self._subs:
                raise RuntimeError("%s::unsubscribe: no subscriber named %s" % (self._name, name))
            self._subs.discard(name)

    def getSubscribersInfo(self):
        self._log.record(self._name, "getSubscribersInfo", [])
        with self._lock:
            return [[n, 500, 0.0] for n in sorted(self._subs)]


class ALSystem:
    def __init__(self, log):
        self._log = log

    def systemVersion(self):
        self._log.record("ALSystem", "systemVersion", [])
        return "2.5.10.7 (fake_pepper)"


class ALTabletService:
    def __init__(self, log):
        self._log = log
        self.url = None

    def showWebview(self, *args):
        self._log.record("ALTabletService", "showWebview", args)
        if args:
            self.url = args[0]
        return True

    def loadUrl(self, url):
        self._log.record("ALTabletService", "loadUrl", [url])
        self.url = url
        return True

    def hideWebview(self):
        self._log.record("ALTabletService", "hideWebview", [])
        return True

    def showImage(self, url):
        self._log.record("ALTabletService", "showImage", [url])
        return True

    def executeJS(self, js):
        self._log.record("ALTabletService", "executeJS", [js])


class ALMotion:
    def __init__(self, log):
        self._log = log
        self.awake = True

    def wakeUp(self):
        self._log.record("ALMotion", "wakeUp", [])
        self.awake = True

    def rest(self):
        self._log.record("ALMotion", "rest", [])
        self.awake = False

    def robotIsWakeUp(self):
        self._log.record("ALMotion", "robotIsWakeUp", [])
        return self.awake


STIMULI = ["People", "Touch", "TabletTouch", "Sound", "Movement", "NavigationMotion"]


class ALBasicAwareness:
    def __init__(self, log):
        self._log = log
        self.enabled = False
        self.engagement = "Unengaged"
        self.tracking = "BodyRotation"
        self.stimuli = {s: True for s in STIMULI}

    def life_defaults(self, on):
        self.enabled = on
        self.engagement, self.tracking = "Unengaged", "BodyRotation"
        self.stimuli = {s: True for s in STIMULI}

    def setEnabled(self, on):
        self._log.record("ALBasicAwareness", "setEnabled", [on])
        self.enabled = bool(on)

    def isEnabled(self):
        return self.enabled

    def startAwareness(self):
        self._log.record("ALBasicAwareness", "startAwareness", [])
        self.enabled = True

    def stopAwareness(self):
        self._log.record("ALBasicAwareness", "stopAwareness", [])
        self.enabled = False

    def isAwarenessRunning(self):
        return self.enabled

    def setEngagementMode(self, mode):
        self._log.record("ALBasicAwareness", "setEngagementMode", [mode])
        if mode not in ("Unengaged", "FullyEngaged", "SemiEngaged"):
            raise RuntimeError("ALBasicAwareness::setEngagementMode: unknown mode %s" % mode)
        self.engagement = mode

    def getEngagementMode(self):
        return self.engagement

    def setTrackingMode(self, mode):
        self._log.record("ALBasicAwareness", "setTrackingMode", [mode])
        if mode not in ("Head", "BodyRotation", "WholeBody", "MoveContextually"):
            raise RuntimeError("ALBasicAwareness::setTrackingMode: unknown mode %s" % mode)
        self.tracking = mode

    def getTrackingMode(self):
        return self.tracking

    def setStimulusDetectionEnabled(self, stimulus, on):
        self._log.record("ALBasicAwareness", "setStimulusDetectionEnabled", [stimulus, on])
        if stimulus not in STIMULI:
            raise RuntimeError("ALBasicAwareness::setStimulusDetectionEnabled: unknown stimulus %s" % stimulus)
        self.stimuli[stimulus] = bool(on)

    def isStimulusDetectionEnabled(self, stimulus):
        return self.stimuli.get(stimulus, False)


class ALDialog:
    """Autonomous Life's dialog: runs while life is on."""

    def __init__(self, log):
        self._log = log
        self.on = False

    def running(self):
        return self.on

    def getActivatedTopics(self):
        return ["lexicon_enu", "basic_channel"] if self.on else []


class ALAutonomousLife:
    def __init__(self, log, state, motion, awareness, dialog):
        self._log = log
        self._motion = motion
        self._awareness = awareness
        self._dialog = dialog
        self.state = None
        self._enter(state)

    def _enter(self, state):
        self.state = state
        on = state in ("solitary", "interactive")
        self._dialog.on = on
        self._awareness.life_defaults(on)
        self._motion.awake = on or state == "safeguard" and self._motion.awake

    def getState(self):
        self._log.record("ALAutonomousLife", "getState", [])
        return self.state

    def setState(self, state):
        self._log.record("ALAutonomousLife", "setState", [state])
        if state not in ("disabled", "solitary", "safeguard"):
            raise RuntimeError("ALAutonomousLife::setState: cannot set state %s" % state)
        self._enter(state)


class Hooks:
    """Calls from the robot's services into the person (set later)."""

    def __init__(self):
        self.person = None

    def say_started(self, text):
        if self.person:
            self.person.on_say_started(spoken_text(text))

    def say_ended(self, text):
        if self.person:
            self.person.on_say_ended(spoken_text(text))

    def vocabulary(self, words, spotting, language):
        if self.person:
            self.person.on_vocabulary(words, spotting, language)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", default="tcp://127.0.0.1:0")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--time-scale", type=float, default=1.0)
    p.add_argument("--calls", default=None, help="call log, JSON Lines (appended)")
    p.add_argument("--truth", default=None, help="what the person did, JSON Lines (appended)")
    p.add_argument("--recipes", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                   "..", "..", "assets", "recipes"))
    p.add_argument("--p-right", type=float, default=0.7)
    p.add_argument("--min-answer-delay", type=float, default=0.8,
                   help="shortest real time (s) between the end of a question and the answer")
    p.add_argument("--tablet", action="store_true", help="also register an ALTabletService")
    p.add_argument("--no-person", action="store_true", help="nobody in front of the robot")
    p.add_argument("--behaviors", default=os.path.join(HERE, "pepper_behaviors.txt"),
                   help="the installed behaviours, one per line")
    p.add_argument("--uninstall", action="append", default=[], metavar="PATH",
                   help="a behaviour this robot lacks (repeatable)")
    p.add_argument("--grammar-bug", type=int, default=0, metavar="N",
                   help="every N-th setVocabulary leaves the recogniser's grammar stuck (0: never)")
    p.add_argument("--grammar-stuck", action="store_true",
                   help="a stuck grammar stays stuck even after a language switch")
    p.add_argument("--languages", default=",".join(LANGUAGES),
                   help="the TTS and recogniser languages installed, comma-separated")
    p.add_argument("--without", action="append", default=[], metavar="SERVICE",
                   help="a service this robot lacks (repeatable)")
    p.add_argument("--life", default="solitary", choices=["solitary", "disabled", "interactive"],
                   help="Autonomous Life's state at start (default solitary, a woken Pepper)")
    p.add_argument("--stale-subscription", default=None, metavar="NAME",
                   help="NAME is subscribed (recogniser and extractors) from the start, as left by a dead client")
    opts = p.parse_args()
    if not (0.01 <= opts.time_scale <= 1000):
        p.error("--time-scale must be between 0.01 and 1000")

    LANGUAGES[:] = [l for l in opts.languages.split(",") if l]
    log = CallLog(opts.calls)
    installed = set(read_behaviors(opts.behaviors)) - set(opts.uninstall)
    world = World()
    hooks = Hooks()
    dialog = ALDialog(log)
    motion = ALMotion(log)
    awareness = ALBasicAwareness(log)
    life = ALAutonomousLife(log, opts.life, motion, awareness, dialog)
    asr = ALSpeechRecognition(log, hooks, opts.grammar_bug, opts.grammar_stuck, opts.stale_subscription, dialog)
    session = qi.Session()
    session.listenStandalone(opts.listen)
    services = [
        ("ALMemory", ALMemory(world, log)),
        ("ALTextToSpeech", ALTextToSpeech(log, opts.time_scale, hooks)),
        ("ALAnimationPlayer", ALAnimationPlayer(log, opts.time_scale, installed)),
        ("ALBehaviorManager", ALBehaviorManager(log, installed)),
        ("ALAutonomousLife", life),
        ("ALDialog", dialog),
        ("ALMotion", motion),
        ("ALBasicAwareness", awareness),
        ("ALSpeechRecognition", asr),
        ("ALPeoplePerception", Extractor("ALPeoplePerception", log, world, opts.stale_subscription)),
        ("ALGazeAnalysis", Extractor("ALGazeAnalysis", log, world, opts.stale_subscription)),
        ("ALFaceCharacteristics", Extractor("ALFaceCharacteristics", log, world, opts.stale_subscription)),
        ("ALFaceDetection", Extractor("ALFaceDetection", log, world, opts.stale_subscription)),
        ("ALSystem", ALSystem(log)),
    ]
    if opts.tablet:
        services.append(("ALTabletService", ALTabletService(log)))
    for name, obj in services:
        if name not in opts.without:
            session.registerService(name, obj)
    url = [e for e in session.endpoints() if e.startswith("tcp://")][0]
    log.note("listening", url=url, pid=os.getpid())
    _stdout.write(url + "\n")
    _stdout.flush()

    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    person = None
    if not opts.no_person:
        person = person_mod.Person(world, asr, log, opts.truth, seed=opts.seed, scale=opts.time_scale, dialog=dialog,
                                   recipes_dir=opts.recipes, p_right=opts.p_right,
                                   min_delay=opts.min_answer_delay)
        hooks.person = person
        person.start()
    while not stop.is_set():
        stop.wait(0.2)
    if person:
        person.stop()
    log.note("stopping")
    try:
        session.close()
    except Exception:
        pass
    # libqi's threads may linger: leave without waiting for them.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
