/* What the tablet shows: the daemon's `tablet` command, which the shim raises
 * as the ALMemory event SarAdapt/Tablet with a JSON string
 * {"text": question or title, "options": [..], "image": url or null};
 * nothing at all (or an empty text and no options) clears the page. */
(function () {
  "use strict";
  var KEY = "SarAdapt/Tablet";

  function show(raw) {
    var data = {};
    try {
      data = typeof raw === "string" ? JSON.parse(raw) : (raw || {});
    } catch (e) {
      return; /* not ours: keep what is shown */
    }
    var text = document.getElementById("text");
    var list = document.getElementById("options");
    var image = document.getElementById("image");
    text.textContent = data.text || "";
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
    document.getElementById("page").className = (data.text || (data.options || []).length || data.image) ? "" : "empty";
  }

  function status(online) {
    document.getElementById("status").className = online ? "online" : "offline";
  }

  window.addEventListener("load", function () {
    SarQi.watch(KEY, show);
    SarQi.start(function () { status(true); }, function () { status(false); });
  });
})();
