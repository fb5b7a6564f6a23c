/* The tablet page: the caregiver's view and the person's view.
 *
 * What the daemon says comes through ALMemory (sar-qi.js):
 *   SarAdapt/State   its state as JSON, on every change and every 2 s:
 *                    {daemon: idle|playing|paused|ended, start, picked,
 *                     session: {session, participant, question, questions,
 *                               score, status} or null,
 *                     last: {session, participant, score, questions, reason},
 *                     participants: [{id, profile, personality, language,
 *                                     condition, sessions, next_condition}],
 *                     more, saves, refused}
 *   SarAdapt/Tablet  the question (or title) and its options, during a game.
 * What the caregiver does goes back as ALMemory events:
 *   SarAdapt/ParticipantSettings  {"id", "profile", "personality",
 *                                  "language", "condition"} (JSON)
 *   SarAdapt/Participant          the id picked, then SarAdapt/Start
 *   SarAdapt/Pause                "pause" or "resume"
 *   SarAdapt/Stop                 "stop"
 * No state for STALE_MS: the daemon (or the shim) is gone, and the page
 * says so. */
(function () {
  "use strict";
  var TABLET = "SarAdapt/Tablet";
  var STATE = "SarAdapt/State";
  var STALE_MS = Number(new URLSearchParams(window.location.search).get("stale_ms")) || 6000;

  var state = null;
  var stateAt = 0;
  var robot = false;       // QiMessaging connected
  var picked = null;       // the participant the caregiver has selected here
  var seenEnd = null;      // the ended session the caregiver has left
  var saving = null;       // {id, after}: a change sent, until the daemon has dealt with it

  function $(id) { return document.getElementById(id); }

  function parse(raw) {
    if (raw === null || raw === undefined) { return null; }
    if (typeof raw !== "string") { return raw; }
    try { return JSON.parse(raw); } catch (e) { return undefined; }
  }

  /* ---- the person's view: the question and its options ---- */
  function showTablet(raw) {
    var data = parse(raw);
    if (data === undefined) { return; } /* not ours: keep what is shown */
    data = data || {};
    var list = $("options");
    var image = $("image");
    $("text").textContent = data.text || "";
    while (list.firstChild) { list.removeChild(list.firstChild); }
    (data.options || []).forEach(function (o) {
      var li = document.createElement("li");
      li.textContent = String(o);
      list.appendChild(li);
    });
    if (data.image) {
      image.src = data.image;
      image.className = "shown";
    } else {
      image.removeAttribute("src");
      image.className = "";
    }
    $("page").className = (data.text || (data.options || []).length || data.image) ? "" : "empty";
  }

  /* ---- the daemon's state ---- */
  function onState(raw) {
    var s = parse(raw);
    if (!s || typeof s !== "object" || !s.daemon) { return; }
    state = s;
    stateAt = Date.now();
    render();
  }

  function find(id) {
    var ps = (state && state.participants) || [];
    for (var i = 0; i < ps.length; i++) { if (ps[i].id === id) { return ps[i]; } }
    return null;
  }

  function fill(p) {
    $("f-id").value = p.id;
    $("f-profile").value = p.profile;
    $("f-personality").value = p.personality;
    $("f-language").value = p.language;
    $("f-condition").value = p.condition;
  }

  function pick(id) {
    picked = id;
    var p = find(id);
    if (p) { fill(p); }
    note("", false);
    render();
  }

  function note(text, ok) {
    $("note").textContent = text;
    $("note").className = ok ? "ok" : "";
  }

  function renderParticipants() {
    var box = $("participants");
    while (box.firstChild) { box.removeChild(box.firstChild); }
    ((state && state.participants) || []).forEach(function (p) {
      var b = document.createElement("button");
      b.type = "button";
      b.className = p.id === picked ? "picked" : "";
      b.setAttribute("data-id", p.id);
      b.appendChild(document.createTextNode(p.id));
      var small = document.createElement("small");
      small.textContent = p.profile + " · " + p.personality + " · " + p.language + " · " +
        p.condition + " · " + p.sessions + " sessions (next: " + p.next_condition + ")";
      b.appendChild(small);
      b.addEventListener("click", function () { pick(p.id); });
      box.appendChild(b);
    });
    if (state && state.more) {
      var more = document.createElement("span");
      more.textContent = "and " + state.more + " more (type the id)";
      box.appendChild(more);
    }
  }

  function view() {
    if (!state) { return "game"; }
    if (state.daemon === "playing" || state.daemon === "paused") { return "game"; }
    if (state.daemon === "ended" && state.last && state.last.session !== seenEnd) { return "ended"; }
    return "caregiver";
  }

  function render() {
    var v = view();
    document.body.className = "view-" + v + (state ? " live" : "");
    if (state) {
      renderParticipants();
      if (saving && (state.saves || 0) > saving.after) {
        var id = saving.id;
        saving = null;
        if (state.refused) {
          note("Not saved: " + state.refused, false);
        } else {
          pick(id);
          note("Saved " + id + ".", true);
          return;
        }
      }
      $("start").disabled = !(picked && find(picked));
      var s = state.session;
      if (s) {
        $("progress").textContent = (s.participant ? s.participant + " · " : "") +
          (s.question ? "question " + s.question + " of " + s.questions : s.status) +
          " · score " + s.score + (state.daemon === "paused" ? " · paused" : "");
      }
      $("pause").textContent = state.daemon === "paused" ? "Resume" : "Pause";
      if (state.last) {
        $("end-score").textContent = state.last.questions ?
          "Score " + state.last.score + " / " + state.last.questions : "No question asked";
        $("end-detail").textContent = (state.last.participant ? state.last.participant + ": " : "") +
          "session " + state.last.session + " ended (" + state.last.reason.replace(/_/g, " ") + ")";
      }
    }
    status();
  }

  function status() {
    var el = $("status");
    if (!robot) {
      el.className = "offline";
      el.textContent = "The robot is not reachable: check that Pepper is on and its tablet is connected.";
    } else if (!state || Date.now() - stateAt > STALE_MS) {
      el.className = "nodaemon";
      el.textContent = "The sar-adapt service on the robot does not answer" +
        (state ? " (nothing for " + Math.round((Date.now() - stateAt) / 1000) + " s)" : "") +
        ": sessions cannot start. Restart the robot or the sar-adapt service.";
    } else {
      el.className = "online";
      el.textContent = "\u2022";
    }
  }

  /* ---- the caregiver's actions ---- */
  function settings() {
    return {
      id: $("f-id").value.trim(),
      profile: $("f-profile").value,
      personality: $("f-personality").value,
      language: $("f-language").value,
      condition: $("f-condition").value.trim() || "learned"
    };
  }

  function save() {
    var s = settings();
    if (!/^[A-Za-z0-9_-]{1,32}$/.test(s.id)) {
      note("A participant id is 1 to 32 letters, digits, - or _ (a pseudonym such as P07, never a name).", false);
      return;
    }
    saving = { id: s.id, after: (state && state.saves) || 0 };
    note("Saving " + s.id + "\u2026", true);
    SarQi.raise("SarAdapt/ParticipantSettings", JSON.stringify(s));
  }

  function start() {
    if (!picked) { return; }
    SarQi.raise("SarAdapt/Participant", picked);
    SarQi.raise("SarAdapt/Start", "start");
    note("Starting a session for " + picked + "\u2026", true);
  }

  window.addEventListener("load", function () {
    $("save").addEventListener("click", save);
    $("start").addEventListener("click", start);
    $("pause").addEventListener("click", function () {
      SarQi.raise("SarAdapt/Pause", state && state.daemon === "paused" ? "resume" : "pause");
    });
    $("stop").addEventListener("click", function () { SarQi.raise("SarAdapt/Stop", "stop"); });
    $("back").addEventListener("click", function () {
      seenEnd = state && state.last ? state.last.session : null;
      note("", false);
      render();
    });
    SarQi.watch(TABLET, showTablet);
    SarQi.watch(STATE, onState);
    SarQi.start(function () { robot = true; status(); },
                function () { robot = false; status(); });
    setInterval(status, 1000);
  });
})();
