// The spacecraft page's job list, kept current from the dashboard's event stream
// (/ui/events, authenticated by the sign-in cookie) instead of reloading the page.
(function () {
  "use strict";
  var box = document.getElementById("jobs-live");
  if (!box || typeof EventSource === "undefined") return;
  var sc = Number(box.dataset.spacecraftId);
  var state = document.getElementById("live-state");
  var pending = null;

  function refresh() {
    pending = null;
    fetch(box.dataset.src, { credentials: "same-origin", cache: "no-store" })
      .then(function (r) { return r.ok ? r.text() : Promise.reject(r.status); })
      .then(function (html) { box.innerHTML = html; box.dataset.updated = String(Date.now()); })
      .catch(function () { if (state) state.textContent = "Live updates: job list could not be read."; });
  }

  function onEvent(ev) {
    var doc;
    try { doc = JSON.parse(ev.data); } catch (e) { return; }
    if (!doc || !doc.data || doc.data.spacecraft_id !== sc) return;
    if (pending === null) pending = setTimeout(refresh, 200);  // one fetch for a burst
  }

  var types = ["estimate.accepted", "bias.jump", "job.failed", "job.dead",
               "approval.created", "uplink.recorded", "spacecraft.stale"];
  var src = new EventSource("/ui/events");
  types.forEach(function (t) { src.addEventListener(t, onEvent); });
  src.onopen = function () {
    if (state) state.textContent = "Live: the job list updates as jobs end (events from /ui/events).";
    box.dataset.live = "open";
  };
  src.onerror = function () {
    if (state) state.textContent = "Live updates interrupted; reconnecting.";
    box.dataset.live = "error";
  };
  // queued -> running transitions have no event: refresh while a job is still active
  setInterval(function () {
    if (box.querySelector('[data-status="queued"], [data-status="running"]')) refresh();
  }, 5000);
})();
