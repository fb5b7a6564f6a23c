# -*- coding: utf-8 -*-
"""A stand-in for NAOqi 2.5's Python 2.7 `qi` module, in-process, for
running the shim under a real Python 2.7 where no libqi for 2.7 exists.

Not libqi: it only mimics what the shim uses (Session.connect/service/
close/isConnected/disconnected/setClientAuthenticatorFactory, remote
methods with `_async=True` futures, ALMemory.subscriber(key).signal) and
what NAOqi 2.5's Python 2 binding hands over: strings as UTF-8 `str`
(bytes), never `unicode`. Every call is appended to $STUB_QI_LOG (JSON
Lines) with the Python type of each argument, so a test can check that the
shim passes native strings to NAOqi.

A scripted person: a face every 0.2 s, person 12345 in PeopleList with
gaze and smile keys, and, 0.3 s after each setVocabulary, WordRecognized
[first word, 0.8].

NAOqi's error texts are byte strings that may hold any bytes (UTF-8 or
not): with STUB_QI_BAD_SUBSCRIBE=1 set, ALFaceCharacteristics.subscribe
fails with such a text; so do setVocabulary of a vocabulary holding
"guasto" and, at once (not through the future), ALAnimationPlayer.run of a
path ending in "Guasto_1".
"""

import json
import os
import threading
import time

# Non-ASCII bytes, some of them not UTF-8, as NAOqi 2.5's Python 2 binding
# hands over an error text.
BAD_TEXT = "NuanceContext::addContext: grammatica gi\xc3\xa0 caricata \xe8\xff"

_LOG_LOCK = threading.Lock()


def _typename(v):
    return type(v).__name__


def _plain(v):
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _types(v):
    if isinstance(v, (list, tuple)):
        return [_types(x) for x in v]
    return _typename(v)


def _log(service, method, args):
    path = os.environ.get("STUB_QI_LOG")
    if not path:
        return
    rec = {"t": time.time(), "service": service, "method": method, "args": _plain(list(args)),
           "types": _types(list(args))}
    with _LOG_LOCK:
        with open(path, "a") as fh:
            fh.write(json.dumps(rec) + "\n")


class Future(object):
    def __init__(self):
        self._done = threading.Event()
        self._value = None
        self._error = None
        self._callbacks = []
        self._lock = threading.Lock()
        self._canceled = False

    def _finish(self, value=None, error=None):
        with self._lock:
            if self._done.is_set():
                return
            self._value, self._error = value, error
            self._done.set()
            cbs = list(self._callbacks)
        for cb in cbs:
            cb(self)

    def addCallback(self, cb):
        with self._lock:
            if not self._done.is_set():
                self._callbacks.append(cb)
                return
        cb(self)

    def wait(self, timeout_ms=None):
        self._done.wait(None if timeout_ms is None else timeout_ms / 1000.0)

    def isFinished(self):
        return self._done.is_set()

    def hasError(self):
        return self._done.is_set() and self._error is not None

    def error(self):
        return self._error

    def value(self, timeout_ms=None):
        self.wait(timeout_ms)
        if self._error is not None:
            raise RuntimeError(self._error)
        return self._value

    def cancel(self):
        self._canceled = True

    def isCanceled(self):
        return False


class Signal(object):
    def __init__(self):
        self._cbs = {}
        self._next = 1
        self._lock = threading.Lock()

    def connect(self, cb):
        with self._lock:
            link = self._next
            self._next += 1
            self._cbs[link] = cb
        return link

    def disconnect(self, link):
        with self._lock:
            return self._cbs.pop(link, None) is not None

    def __call__(self, *args):
        with self._lock:
            cbs = list(self._cbs.values())
        for cb in cbs:
            cb(*args)


class _Proxy(object):
    """A remote service: every public method of the implementation, sync or
    with _async=True."""

    def __init__(self, name, impl):
        self._name = name
        self._impl = impl
        for attr in dir(impl):
            if attr.startswith("_"):
                continue
            member = getattr(impl, attr)
            if callable(member):
                setattr(self, attr, self._method(attr, member))

    def _method(self, attr, member):
        name = self._name

        def call(*args, **kwargs):
            is_async = kwargs.pop("_async", False)
            if kwargs:
                raise TypeError("unexpected keyword arguments %r" % kwargs)
            _log(name, attr, args)
            if attr == "run" and args and str(args[0]).endswith("Guasto_1"):
                raise RuntimeError("ALAnimationPlayer::run: " + BAD_TEXT)
            if not is_async:
                return member(*args)
            fut = Future()

            def run():
                try:
                    fut._finish(value=member(*args))
                except Exception as e:
                    fut._finish(error="%s: %s" % (type(e).__name__, e))

            t = threading.Thread(target=run)
            t.daemon = True
            t.start()
            return fut

        return call


class _Subscriber(object):
    def __init__(self):
        self.signal = Signal()


class _Robot(object):
    """The stub NAOqi, shared by all sessions of the process."""

    def __init__(self):
        self.lock = threading.Lock()
        self.data = {}
        self.subs = {}
        self.tts_lock = threading.Lock()
        self.stop_event = threading.Event()
        self.vocabulary = []
        self.started = False

    def start(self):
        with self.lock:
            if self.started:
                return
            self.started = True
        t = threading.Thread(target=self._person)
        t.daemon = True
        t.start()

    def subscriber(self, key):
        with self.lock:
            s = self.subs.get(key)
            if s is None:
                s = _Subscriber()
                self.subs[key] = s
            return s

    def fire(self, key, value):
        with self.lock:
            self.data[key] = value
            s = self.subs.get(key)
        if s is not None:
            s.signal(value)

    def _person(self):
        pid = 12345
        base = "PeoplePerception/Person/%d/" % pid
        self.fire("PeoplePerception/JustArrived", pid)
        n = 0
        while True:
            with self.lock:
                self.data["PeoplePerception/PeopleList"] = [pid]
                self.data[base + "GazeDirection"] = [0.01 * (n % 5), -0.02]
                self.data[base + "IsLookingAtRobot"] = True
                self.data[base + "LookingAtRobotScore"] = 0.9
                self.data[base + "SmileProperties"] = [0.5 + 0.01 * (n % 3), 0.8]
                self.data[base + "HeadAngles"] = [0.0, 0.0, 0.0]
            if n % 2 == 0:
                self.fire("FaceDetected", [[int(time.time()), 0], [[[0, 0.1, -0.05, 0.2, 0.2], [3, 0.0, "", [], [], [], [], [], []]],
                                                                  [0, []]], [0.0] * 6, [0.0] * 6, 0])
            n += 1
            time.sleep(0.1)


_ROBOT = _Robot()


class _ALMemory(object):
    def getData(self, key):
        with _ROBOT.lock:
            if key not in _ROBOT.data:
                raise RuntimeError("ALMemory::getData: key %s not found" % key)
            return _ROBOT.data[key]

    def getListData(self, keys):
        with _ROBOT.lock:
            return [_ROBOT.data.get(k) for k in keys]

    def raiseEvent(self, key, value):
        _ROBOT.fire(key, value)

    def insertData(self, key, value):
        with _ROBOT.lock:
            _ROBOT.data[key] = value

    def subscriber(self, key):
        return _ROBOT.subscriber(key)


class _ALTextToSpeech(object):
    def getAvailableLanguages(self):
        return ["Italian", "English"]

    def setLanguage(self, language):
        if language not in ("Italian", "English"):
            raise RuntimeError("ALTextToSpeech::setLanguage: language %s is not installed" % language)

    def say(self, text, language=None):
        if not isinstance(text, str):
            raise RuntimeError("ALTextToSpeech::say: text must be a string")
        with _ROBOT.tts_lock:
            _ROBOT.stop_event.clear()
            _ROBOT.stop_event.wait(min(2.0, 0.004 * len(text)))

    def stopAll(self):
        _ROBOT.stop_event.set()


class _ALAnimationPlayer(object):
    def run(self, name):
        time.sleep(0.1)

    def runTag(self, tag):
        time.sleep(0.1)


class _ALSpeechRecognition(object):
    def __init__(self):
        self.subscribers = set()
        self.paused = False

    def getAvailableLanguages(self):
        return ["Italian", "English"]

    def subscribe(self, name):
        self.subscribers.add(name)

    def unsubscribe(self, name):
        self.subscribers.discard(name)

    def pause(self, paused):
        self.paused = bool(paused)

    def setLanguage(self, language):
        if self.subscribers and not self.paused:
            raise RuntimeError("ALSpeechRecognition::setLanguage: engine running")
        if language not in ("Italian", "English"):
            raise RuntimeError("ALSpeechRecognition::setLanguage: language %s is not installed" % language)

    def setVocabulary(self, words, spotting):
        if self.subscribers and not self.paused:
            raise RuntimeError("ALSpeechRecognition::setVocabulary: engine running")
        if "guasto" in words:
            raise RuntimeError("ALSpeechRecognition::setVocabulary: " + BAD_TEXT)
        _ROBOT.vocabulary = list(words)
        if words:
            t = threading.Timer(0.3, _ROBOT.fire, args=("WordRecognized", [words[0], 0.8]))
            t.daemon = True
            t.start()


class _Extractor(object):
    def __init__(self, fails=False):
        self.fails = fails

    def subscribe(self, name):
        if self.fails:
            raise RuntimeError("ALFaceCharacteristics::subscribe: " + BAD_TEXT)

    def unsubscribe(self, name):
        pass


class _ALBehaviorManager(object):
    def isBehaviorInstalled(self, name):
        return name.startswith("animations/Stand/Gestures/Hey_")


class _ALSystem(object):
    def systemVersion(self):
        return "2.5.10.7 (py2 stub)"


_SERVICES = {}


def _services():
    if not _SERVICES:
        _SERVICES.update({
            "ALMemory": _ALMemory(),
            "ALTextToSpeech": _ALTextToSpeech(),
            "ALAnimationPlayer": _ALAnimationPlayer(),
            "ALSpeechRecognition": _ALSpeechRecognition(),
            "ALPeoplePerception": _Extractor(),
            "ALGazeAnalysis": _Extractor(),
            "ALFaceCharacteristics": _Extractor(fails=os.environ.get("STUB_QI_BAD_SUBSCRIBE") == "1"),
            "ALFaceDetection": _Extractor(),
            "ALSystem": _ALSystem(),
            "ALBehaviorManager": _ALBehaviorManager(),
        })
    return _SERVICES


class Session(object):
    def __init__(self):
        self.disconnected = Signal()
        self._connected = False
        self._factory = None

    def setClientAuthenticatorFactory(self, factory):
        self._factory = factory
        auth = factory.newAuthenticator().initialAuthData()
        _log("Session", "setClientAuthenticatorFactory", [auth.get("user"), auth.get("token")])

    def connect(self, url):
        _log("Session", "connect", [url])
        if not isinstance(url, str) or not url.startswith("tcp://stub"):
            raise RuntimeError("Connect error: 111: Connection refused")
        self._connected = True
        _ROBOT.start()

    def isConnected(self):
        return self._connected

    def service(self, name):
        impl = _services().get(name)
        if impl is None:
            raise RuntimeError("Cannot find service '%s' in index" % name)
        return _Proxy(name, impl)

    def close(self):
        self._connected = False
