/* The browser test's /libs/qi/2/qi.js: NAOqi's QiSession(connected,
 * disconnected) with the one service the page uses, ALMemory (getData,
 * raiseEvent, subscriber(key).signal.connect), carried by tests/tablet/
 * qi_bridge.py to a real libqi session (the fake Pepper). The session is
 * "connected" once the bridge answers and "disconnected" when it stops
 * answering (NAOqi gone). */
(function () {
  "use strict";
  window.QiSession = function (connected, disconnected) {
    var callbacks = {};
    var next = 0;
    var up = false;

    function post(path, body) {
      return fetch(path, { method: "POST", body: JSON.stringify(body) })
        .then(function (r) { if (!r.ok) { throw new Error("HTTP " + r.status); } return r.json(); })
        .then(function (j) { if (!j.ok) { throw new Error(j.error); } return j.value; });
    }

    var memory = {
      getData: function (key) { return post("/qi/call", { method: "getData", args: [key] }); },
      raiseEvent: function (key, value) {
        return post("/qi/call", { method: "raiseEvent", args: [key, value] });
      },
      subscriber: function (key) {
        return post("/qi/subscribe", { key: key }).then(function () {
          return {
            signal: {
              connect: function (cb) {
                (callbacks[key] = callbacks[key] || []).push(cb);
                return Promise.resolve(1);
              }
            }
          };
        });
      }
    };
    var session = {
      service: function (name) {
        return name === "ALMemory" ? Promise.resolve(memory) : Promise.reject(new Error("no " + name));
      }
    };

    function poll() {
      fetch("/qi/events?since=" + next)
        .then(function (r) { if (!r.ok) { throw new Error("HTTP " + r.status); } return r.json(); })
        .then(function (j) {
          if (!up) { up = true; connected(session); }
          next = j.next;
          j.events.forEach(function (e) {
            (callbacks[e[0]] || []).forEach(function (cb) { cb(e[1]); });
          });
          setTimeout(poll, 0);
        }, function () {
          if (up) { up = false; if (disconnected) { disconnected(); } }
          setTimeout(poll, 500);
        });
    }
    poll();
  };
})();
