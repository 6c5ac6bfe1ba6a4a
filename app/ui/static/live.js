// The spacecraft page's job list, kept current from the dashboard's event stream
// (/ui/events, authenticated by the sign-in cookie): job.started, job.succeeded, job.failed
// and job.dead update their row in place from the event's data, without fetching the table.
// The table is fetched only for a job that is not in it (begun since the page was drawn),
// after a reconnection, and every 60 s while the stream is down and a job is still active.
(function () {
  "use strict";
  var box = document.getElementById("jobs-live");
  if (!box || typeof EventSource === "undefined") return;
  var sc = Number(box.dataset.spacecraftId);
  var state = document.getElementById("live-state");
  var FALLBACK_MS = 60000;
  var STATUS = { "job.started": "running", "job.succeeded": "succeeded",
                 "job.failed": "failed", "job.dead": "failed" };
  var FINAL = { succeeded: true, failed: true };
  var pending = null;
  var interrupted = false;

  function say(text) { if (state) state.textContent = text; }

  function refresh() {
    pending = null;
    box.dataset.fetches = String(Number(box.dataset.fetches || "0") + 1);
    fetch(box.dataset.src, { credentials: "same-origin", cache: "no-store" })
      .then(function (r) { return r.ok ? r.text() : Promise.reject(r.status); })
      .then(function (html) { box.innerHTML = html; box.dataset.updated = String(Date.now()); })
      .catch(function () { say("Live updates: the job list could not be read."); });
  }

  function later() { if (pending === null) pending = setTimeout(refresh, 200); }

  function detail(type, d) {
    if (type === "job.succeeded") {
      var r = d.result || {};
      if (r.estimate_id !== undefined && r.estimate_id !== null) {
        return "estimate " + r.estimate_id + (r.alert ? " \u00b7 alert" : "");
      }
      if (r.estimate_ids) {
        return "estimates " + Object.keys(r.estimate_ids).map(function (k) {
          return r.estimate_ids[k];
        }).join(", ");
      }
      return "";
    }
    if (type === "job.failed" || type === "job.dead") {
      return String(d.error || "").split("\n")[0].slice(0, 200);
    }
    return "";
  }

  function onJob(ev) {
    var doc;
    try { doc = JSON.parse(ev.data); } catch (e) { return; }
    var d = doc && doc.data;
    if (!d || d.spacecraft_id !== sc) return;
    var row = box.querySelector('tr[data-job-id="' + Number(d.job_id) + '"]');
    if (!row) { later(); return; }
    var status = STATUS[ev.type];
    // events arrive in order; a row already final (a fetch raced ahead) is not moved back
    if (FINAL[row.dataset.status] && !FINAL[status]) return;
    row.dataset.status = status;
    row.dataset.eventId = String(d.event_id);
    var badge = row.querySelector(".badge");
    if (badge) {
      badge.className = "badge status-" + status;
      badge.textContent = status + (ev.type === "job.dead" ? " (dead)" : "");
    }
    var dur = row.querySelector("td.duration");
    if (dur && typeof d.duration_s === "number") dur.textContent = d.duration_s.toFixed(1) + " s";
    var det = row.querySelector("td.detail");
    if (det) det.textContent = detail(ev.type, d);
    box.dataset.updated = String(Date.now());
  }

  var src = new EventSource("/ui/events?after=" + Number(box.dataset.eventsAfter || "0"));
  Object.keys(STATUS).forEach(function (t) { src.addEventListener(t, onJob); });
  src.onopen = function () {
    say("Live: the job list follows the job events of /ui/events.");
    box.dataset.live = "open";
    if (interrupted) { interrupted = false; refresh(); }  // what changed while away
  };
  src.onerror = function () {
    say("Live updates interrupted; reconnecting.");
    box.dataset.live = "error";
    interrupted = true;
  };
  setInterval(function () {
    if (src.readyState === EventSource.OPEN) return;
    if (box.querySelector('[data-status="queued"], [data-status="running"]')) refresh();
  }, FALLBACK_MS);
})();
