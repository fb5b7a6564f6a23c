"""The simulated person in front of the fake Pepper (fake_pepper.py).

Deterministic for a seed: every choice about question q (of recipe R) at
attempt a comes from random.Random("SEED/R/q/a"), so what the person does
does not depend on when things happen. Needs Python 3.11+ (tomllib) to read
the recipes; without them the person answers with a random vocabulary word.

- About 0.3 s after the start a person (id 12345) is in front of the
  robot. Every 0.1 s (real time) each extractor that has a subscriber (as
  on NAOqi, none works without one) writes what it sees:
  ALPeoplePerception PeopleList [12345], IsFaceDetected and IsVisible (and
  PeoplePerception/JustArrived once it sees the person); ALFaceDetection
  FaceDetected (NAOqi's layout) every other frame; ALGazeAnalysis
  GazeDirection [yaw, pitch] (the eyes relative to the face: the rest of
  a look, noisier), HeadAngles [yaw, pitch, roll] (the head turns 60-85 %
  of a look),
  IsLookingAtRobot, LookingAtRobotScore (insertData), with the events
  GazeAnalysis/PersonStartsLookingAtRobot / PersonStopsLookingAtRobot on a
  change of looking; ALFaceCharacteristics SmileProperties [degree,
  confidence] and FaceCharacteristics/PersonSmiling when the degree passes
  0.7. Keys nobody updates keep their last values, as ALMemory does.
- The test can move the person with the ALMemory event FakePepper/Person:
  "away" (turns away: the face is lost, IsFaceDetected false, FaceDetected
  [] once; the gaze and smile keys stop updating and keep their last
  values), "leave" (also IsVisible false; after 2 s JustLeft and an empty
  PeopleList) and "back".
- Between questions the person looks at the robot without smiling. When a
  question starts being said (its recipe prompt is in the text), the person
  shows the gaze class (robot, tablet, up, left, right) and smile class
  (none, smiling, broad) drawn for it, until they have answered.
- Answers come after the robot has asked: when a `say` that contains "?"
  ends and the vocabulary set since the last answer is still unanswered,
  after max(--min-answer-delay, 1..3 s / scale): the right option's phrase
  with probability --p-right (else another option's), or "si"/"yes" for the
  yes/no vocabulary, as WordRecognized [phrase, confidence] (wrapped as
  "<...> phrase <...>" with word spotting), confidence 0.55..0.95,
  sometimes a second hypothesis far below the daemon's threshold. Only
  while ALSpeechRecognition runs (subscribed, not paused), and not while
  Autonomous Life's ALDialog runs (it takes the answer): otherwise the
  answer is not heard. A `say` that starts before the answer cancels it.
- Each answer is written to --truth (JSON Lines): question index, attempt,
  right, option, phrase, confidence, gaze, smile, heard, and for a heard
  answer `raised_t`, the time (time.time()) just before WordRecognized
  was raised.
"""

import json
import math
import os
import random
import threading
import sys
import time

try:
    import tomllib
except ImportError:  # Python < 3.11
    tomllib = None

PERSON_ID = 12345
FRAME_S = 0.1
GAZE = ["robot", "tablet", "up", "left", "right"]
SMILE = ["none", "smiling", "broad"]
GAZE_CENTER = {
    "robot": (0.0, 0.0),
    "tablet": (0.0, 0.45),
    "up": (0.0, -0.45),
    "left": (-0.6, 0.0),
    "right": (0.6, 0.0),
}
SMILE_CENTER = {"none": 0.1, "smiling": 0.5, "broad": 0.85}
YES = {"Italian": "sì", "English": "yes"}
LANG_CODE = {"Italian": "it", "English": "en"}
OR_WORD = {"it": " oppure ", "en": " or "}


def norm(s):
    s = s.lower().replace("<...>", " ")
    for a, b in (("à", "a"), ("è", "e"), ("é", "e"), ("ì", "i"), ("ò", "o"), ("ù", "u")):
        s = s.replace(a, b)
    return " ".join("".join(c if c.isalnum() or c == "'" else " " for c in s).split())


def load_questions(recipes_dir):
    """[(recipe id, index, {lang: prompt}, correct, [option display texts per lang])]"""
    out = []
    if tomllib is None:
        sys.stderr.write("person: no tomllib (Python < 3.11): the recipes' answers are unknown\n")
        return out
    if not os.path.isdir(recipes_dir):
        sys.stderr.write("person: no recipes in %s\n" % recipes_dir)
        return out
    for name in sorted(os.listdir(recipes_dir)):
        if not name.endswith(".toml"):
            continue
        with open(os.path.join(recipes_dir, name), "rb") as fh:
            r = tomllib.load(fh)
        ingredients = {i["id"]: i for i in r.get("ingredients", [])}
        for idx, q in enumerate(r.get("questions", [])):
            opts = {}
            for lang in ("it", "en"):
                texts = []
                for o in q["options"]:
                    if q.get("kind") == "weight":
                        unit = {"it": ("grammo", "grammi"), "en": ("gram", "grams")}[lang][0 if o == 1 else 1]
                        texts.append("%d %s" % (o, unit))
                    else:
                        texts.append(ingredients[o]["name"][lang])
                opts[lang] = texts
            out.append((r.get("id", name), idx, q["prompt"], q["correct"], opts))
    return out


class Person:
    def __init__(self, world, asr, log, truth_path, seed, scale, recipes_dir, p_right=0.7, min_delay=0.8,
                 dialog=None):
        self.w = world
        self.asr = asr
        self.dialog = dialog
        self.log = log
        self.truth = open(truth_path, "a", encoding="utf-8") if truth_path else None
        self.seed = seed
        self.scale = scale
        self.p_right = p_right
        self.min_delay = min_delay
        self.questions = load_questions(recipes_dir)
        self.noise = random.Random("%d/noise" % seed)
        self.lock = threading.Lock()
        self.stop_flag = threading.Event()
        self.thread = None
        # What the person shows now.
        self.gaze = "robot"
        self.smile = "none"
        self.looking = None
        self.smiling_event = False
        # The conversation.
        self.vocab = []
        self.spotting = False
        self.language = "Italian"
        self.vocab_generation = 0
        self.answered_generation = 0
        self.where = "here"  # here | away | left (FakePepper/Person)
        self.current = None  # the plan for the question being asked
        self.attempts = {}
        self.token = 0
        self.answers = 0

    # ---- lifecycle ----

    def start(self):
        self.thread = threading.Thread(target=self._run, name="person", daemon=True)
        self.thread.start()

    def stop(self):
        self.stop_flag.set()
        if self.thread:
            self.thread.join(2.0)

    # ---- hooks from the services ----

    def on_control(self, what):
        """FakePepper/Person: away, leave or back."""
        with self.lock:
            if what in ("away", "leave", "back"):
                self.where = {"away": "away", "leave": "left", "back": "here"}[what]
                self.log.note("person_" + what)

    def on_vocabulary(self, words, spotting, language):
        with self.lock:
            self.vocab = words
            self.spotting = spotting
            self.language = language
            self.vocab_generation += 1

    def on_say_started(self, text):
        with self.lock:
            self.token += 1  # a pending answer is cancelled
            q = self._find_question(text)
            if q is None:
                return
            key = (q[0], q[1])
            attempt = self.attempts.get(key, 0) + 1
            self.attempts[key] = attempt
            rng = random.Random("%d/%s/%d/%d" % (self.seed, q[0], q[1], attempt))
            if attempt == 1:
                gaze = rng.choice(GAZE)
                smile = rng.choice(SMILE)
                right = rng.random() < self.p_right
            else:  # the same person, asked again: same look, same answer
                prev = self.current if self.current and self.current["key"] == key else None
                first = random.Random("%d/%s/%d/1" % (self.seed, q[0], q[1]))
                gaze = prev["gaze"] if prev else first.choice(GAZE)
                smile = prev["smile"] if prev else first.choice(SMILE)
                right = prev["right"] if prev else (first.random() < self.p_right)
                rng.random(), rng.random(), rng.random()
            self.current = {
                "key": key, "recipe": q[0], "question": q[1], "attempt": attempt,
                "prompt": q[2], "correct": q[3], "options": q[4],
                "gaze": gaze, "smile": smile, "right": right, "rng": rng, "text": text,
            }
            self.gaze, self.smile = gaze, smile

    def on_say_ended(self, text):
        with self.lock:
            if "?" not in text or self.vocab_generation == self.answered_generation:
                return
            generation = self.vocab_generation
            token = self.token
            plan = self.current if (self.current and self.current["text"] == text) else None
            rng = plan["rng"] if plan else random.Random("%d/other/%d" % (self.seed, generation))
            delay = max(self.min_delay, rng.uniform(1.0, 3.0) / self.scale)
        t = threading.Timer(delay, self._answer, args=(token, generation, plan, rng))
        t.daemon = True
        t.start()

    # ---- answering ----

    def _find_question(self, text):
        t = norm(text)
        for q in self.questions:
            for lang, prompt in q[2].items():
                if norm(prompt) in t:
                    return q
        return None

    def _options_from_text(self, plan, lang):
        """The options as the robot said them, after the prompt."""
        text = plan["text"]
        prompt = plan["prompt"][lang]
        i = text.find(prompt)
        if i < 0:
            return None
        rest = text[i + len(prompt):].strip().rstrip("?").strip()
        last = rest.rsplit(OR_WORD[lang], 1)
        if len(last) != 2:
            return None
        opts = [o.strip() for o in last[0].split(", ")] + [last[1].strip()]
        return opts if len(opts) == len(plan["options"][lang]) else None

    def _answer(self, token, generation, plan, rng):
        with self.lock:
            if token != self.token or self.stop_flag.is_set():
                self.log.note("answer_cancelled", generation=generation)
                return
            lang = LANG_CODE.get(self.language, "it")
            vocab_norm = {norm(w): w for w in self.vocab}
            record = {"t": time.time(), "generation": generation}
            if plan is not None:
                said = self._options_from_text(plan, lang) or plan["options"][lang]
                n = len(said)
                if plan["right"] or n < 2:
                    option = plan["correct"]
                else:
                    option = rng.choice([i for i in range(n) if i != plan["correct"]])
                phrase = said[option]
                in_vocab = norm(phrase) in vocab_norm
                record.update({
                    "kind": "answer", "recipe": plan["recipe"], "question": plan["question"],
                    "attempt": plan["attempt"], "right": option == plan["correct"], "option": option,
                    "correct": plan["correct"], "gaze": plan["gaze"], "smile": plan["smile"],
                    "in_vocabulary": in_vocab,
                })
            elif YES.get(self.language) and norm(YES[self.language]) in vocab_norm:
                phrase = vocab_norm[norm(YES[self.language])]
                record.update({"kind": "ready", "answer": "yes"})
            elif self.vocab:
                phrase = rng.choice(self.vocab)
                record.update({"kind": "unknown_question"})
            else:
                return
            conf = round(rng.uniform(0.55, 0.95), 3)
            shown = "<...> %s <...>" % phrase if self.spotting else phrase
            value = [shown, conf]
            if rng.random() < 0.3:
                others = [w for w in self.vocab if norm(w) != norm(phrase)]
                if others:
                    value += [("<...> %s <...>" % rng.choice(others)) if self.spotting else rng.choice(others),
                              round(conf * 0.3, 3)]
            heard = self.asr.running()
            taken = heard and self.dialog is not None and self.dialog.running()
            if taken:
                # Autonomous Life's dialog holds the recogniser: it takes
                # the answer (and talks back); the robot's game never hears it.
                heard = False
            record.update({"phrase": phrase, "confidence": conf, "value": value, "heard": heard,
                           "taken_by_dialog": taken})
            self.answered_generation = generation
            self.answers += 1
            if plan is not None:
                # Answered: back to looking at the robot, no smile.
                self.current = None
                self.gaze, self.smile = "robot", "none"
        if heard:
            # When NAOqi raised it: the start of the answer -> feedback latency.
            record["raised_t"] = time.time()
            self.w.raise_event("WordRecognized", value)
        self.log.note("person_said", **{k: v for k, v in record.items() if k != "t"})
        if record.get("taken_by_dialog"):
            self.log.note("dialog_said", text="Sorry, I didn't get that.", heard=phrase)
        if self.truth:
            self.truth.write(json.dumps(record, ensure_ascii=False) + "\n")
            self.truth.flush()

    # ---- perception ----

    def _run(self):
        if self.stop_flag.wait(0.3):
            return
        self.w.subscriber("FakePepper/Person").signal.connect(self.on_control)
        base = "PeoplePerception/Person/%d/" % PERSON_ID
        self.log.note("person_arrived", id=PERSON_ID)
        n = 0
        announced = False  # JustArrived raised since ALPeoplePerception runs
        left_at = None
        face_shown = False
        next_t = time.monotonic()
        while not self.stop_flag.is_set():
            with self.lock:
                gaze, smile, where = self.gaze, self.smile, self.where
            r = self.noise
            head, eyes = self._head_and_eyes(gaze, r)
            score = r.gauss(0.85, 0.05) if gaze == "robot" else r.gauss(0.15, 0.05)
            score = max(0.0, min(1.0, score))
            looking = score >= 0.6
            degree = max(0.0, min(1.0, r.gauss(SMILE_CENTER[smile], 0.04)))
            confidence = max(0.0, min(1.0, r.gauss(0.8, 0.05)))
            now = time.time()
            face = where == "here"
            if self.w.running("ALPeoplePerception"):
                if where == "left":
                    left_at = left_at or time.monotonic()
                    self.w.insert(base + "IsVisible", False)
                    self.w.insert(base + "IsFaceDetected", False)
                    if announced and time.monotonic() - left_at >= 2.0:
                        self.w.insert("PeoplePerception/PeopleList", [])
                        self.w.raise_event("PeoplePerception/JustLeft", PERSON_ID)
                        announced = False
                else:
                    left_at = None
                    self.w.insert(base + "IsVisible", True)
                    self.w.insert(base + "IsFaceDetected", face)
                    self.w.insert("PeoplePerception/PeopleList", [PERSON_ID])
                    if not announced:
                        self.w.raise_event("PeoplePerception/JustArrived", PERSON_ID)
                        announced = True
            else:
                announced = False
            if face and self.w.running("ALGazeAnalysis"):
                self.w.insert(base + "GazeDirection", eyes)
                self.w.insert(base + "HeadAngles", head)
                self.w.insert(base + "IsLookingAtRobot", looking)
                self.w.insert(base + "LookingAtRobotScore", score)
                if looking != self.looking:
                    key = ("GazeAnalysis/PersonStartsLookingAtRobot" if looking
                           else "GazeAnalysis/PersonStopsLookingAtRobot")
                    if self.looking is not None or looking:
                        self.w.raise_event(key, PERSON_ID)
                    self.looking = looking
            if face and self.w.running("ALFaceCharacteristics"):
                self.w.insert(base + "SmileProperties", [degree, confidence])
                if degree >= 0.7 and not self.smiling_event:
                    self.w.raise_event("FaceCharacteristics/PersonSmiling", PERSON_ID)
                self.smiling_event = degree >= 0.7
            if self.w.running("ALFaceDetection"):
                if face and n % 2 == 0:
                    self.w.raise_event("FaceDetected", self._face(now, r))
                    face_shown = True
                elif not face and face_shown:
                    self.w.raise_event("FaceDetected", [])
                    face_shown = False
            n += 1
            next_t += FRAME_S
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()
                delay = 0
            self.stop_flag.wait(delay)

    @staticmethod
    def _head_and_eyes(gaze, r):
        """HeadAngles [yaw, pitch, roll] and GazeDirection [yaw, pitch] of a
        look at `gaze`: the head turns 60-85 % of the way, the eyes (relative
        to the face) the rest; the eyes' estimate is the noisier."""
        cy, cp = GAZE_CENTER[gaze]
        share = r.uniform(0.6, 0.85)

        def clip(x):
            return max(-3.1, min(3.1, x))

        head = [clip(r.gauss(share * cy, 0.05)), clip(r.gauss(share * cp, 0.05)), clip(r.gauss(0.0, 0.03))]
        eyes = [clip(r.gauss((1 - share) * cy, 0.10)), clip(r.gauss((1 - share) * cp, 0.10))]
        return head, eyes

    @staticmethod
    def _face(ts, r):
        """A FaceDetected value with one face, NAOqi's layout."""
        sec = math.floor(ts)
        usec = int((ts - sec) * 1e6)
        alpha, beta = r.gauss(0.0, 0.03), r.gauss(-0.05, 0.03)
        size = max(0.05, min(0.5, r.gauss(0.2, 0.01)))

        def pts(k, x, y):
            return [x + 0.01 * i if i % 2 == 0 else y - 0.005 * i for i in range(k)]

        shape = [0, alpha, beta, size, size]
        extra = [3, 0.0, "", pts(8, alpha + 0.04, beta - 0.03), pts(8, alpha - 0.04, beta - 0.03),
                 pts(6, alpha + 0.05, beta - 0.05), pts(6, alpha - 0.05, beta - 0.05), pts(6, alpha, beta),
                 pts(8, alpha, beta + 0.04)]
        reco = [0, []]
        pose = [0.05, 0.0, 0.45, 0.0, 0.12, 0.0]
        return [[int(sec), usec], [[shape, extra], reco], pose, [0.05, 0.0, 1.12, 0.0, 0.12, 0.0], 0]
