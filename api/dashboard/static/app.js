// The posetrellis dashboard: plain JavaScript, no build step, no third-party code. It calls the /v1 API with
// the token kept in this tab's sessionStorage, sent only as the Authorization header (never in a URL, so no
// access log holds it). Pages are hash routes; every control is a link, a button or a form field.
"use strict";

(() => {
  const TOKEN_KEY = "posetrellis.token";
  const SVG_NS = "http://www.w3.org/2000/svg";
  // the overlay's colours per track (services/render/overlay.py, BGR there), so both views agree
  const PERSON_COLOURS = ["#ffdc28", "#2878ff", "#50ff50", "#ff50dc", "#ff3c3c"];
  const BONES = [
    ["torso", "head"],
    ["l_shoulder", "r_shoulder"],
    ["torso", "l_shoulder"],
    ["torso", "r_shoulder"],
    ["l_shoulder", "l_elbow"],
    ["l_elbow", "l_wrist"],
    ["r_shoulder", "r_elbow"],
    ["r_elbow", "r_wrist"],
  ];
  const ACTIVE = new Set(["queued", "running"]);

  const main = document.getElementById("main");
  const nav = document.getElementById("nav");
  let page = 0; // bumped on every route change: work of an older page stops
  let openapi = null;

  // -- small helpers ----------------------------------------------------------------------------------
  function el(tag, attrs, ...children) {
    return build(document.createElement(tag), attrs, children);
  }

  function svg(tag, attrs, ...children) {
    return build(document.createElementNS(SVG_NS, tag), attrs, children);
  }

  function build(node, attrs, children) {
    for (const [key, value] of Object.entries(attrs || {})) {
      if (value === null || value === undefined || value === false) continue;
      if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
      else if (key === "text") node.textContent = value;
      else if (key === "dataset") Object.assign(node.dataset, value);
      else node.setAttribute(key, value === true ? "" : String(value));
    }
    for (const child of children.flat()) {
      if (child === null || child === undefined || child === false) continue;
      node.append(child instanceof Node ? child : document.createTextNode(String(child)));
    }
    return node;
  }

  function num(value, digits, unit) {
    if (value === null || value === undefined || Number.isNaN(value)) return "—";
    return value.toFixed(digits) + (unit ? " " + unit : "");
  }

  function when(stamp) {
    return stamp ? new Date(stamp).toLocaleString() : "—";
  }

  function mb(bytes) {
    return (bytes / 1e6).toFixed(bytes < 1e7 ? 2 : 0) + " MB";
  }

  function setText(node, text) {
    // unchanged text is left alone, so live regions announce changes only
    if (node.textContent !== text) node.textContent = text;
  }

  function token() {
    return sessionStorage.getItem(TOKEN_KEY);
  }

  function alive(mine) {
    return mine === page;
  }

  function every(ms, fn, where) {
    // run fn now and then every ms while it returns true and the page is still shown; a failed poll is
    // said in words in `where` (hidden again by the next good one) and tried again, except a refused token
    const mine = page;
    const tick = async () => {
      if (!alive(mine)) return;
      let again = false;
      try {
        again = await fn();
        if (where) where.hidden = true;
      } catch (err) {
        again = !(err instanceof ApiError && err.status === 401);
        if (where && alive(mine) && again) problem(where, err);
      }
      if (again && alive(mine)) setTimeout(tick, ms);
    };
    tick();
  }

  class ApiError extends Error {
    constructor(status, detail) {
      super(detail);
      this.status = status;
    }
  }

  function detailText(detail, fallback) {
    if (typeof detail === "string") return detail;
    if (Array.isArray(detail)) {
      return detail.map((e) => `${(e.loc || []).filter((x) => x !== "body").join(".")}: ${e.msg}`).join("; ");
    }
    return fallback;
  }

  async function api(path, options = {}) {
    const headers = { Authorization: `Bearer ${token()}`, ...(options.headers || {}) };
    let response;
    try {
      response = await fetch(path, { ...options, headers });
    } catch (err) {
      throw new ApiError(0, "the server does not answer; is it running?");
    }
    if (!response.ok) {
      let detail = response.statusText;
      try {
        detail = detailText((await response.json()).detail, detail);
      } catch (err) {
        // not JSON: keep the status text
      }
      if (response.status === 401) signOut(`Your token was refused: ${detail}`);
      throw new ApiError(response.status, detail);
    }
    if (options.raw) return response;
    return response.status === 204 ? null : response.json();
  }

  function postJson(path, body) {
    return api(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
  }

  async function create(path, body, pages, what, where) {
    // POST a new job or benchmark and show its page, or say in words why it was refused
    try {
      const made = await postJson(path, body);
      location.hash = `${pages}/${made.id}`;
    } catch (err) {
      problem(where, new Error(`The ${what} was refused: ${err.message}`));
    }
  }

  async function configNames() {
    // the job configurations the API accepts, from its own schema (one list, kept by the server)
    if (!openapi) openapi = await (await fetch("/openapi.json")).json();
    return openapi.components.schemas.JobCreate.properties.config.enum;
  }

  async function allSequences() {
    return (await api("/v1/sequences?limit=500")).items;
  }

  function show(title, ...content) {
    const heading = el("h1", { tabindex: "-1", text: title });
    main.replaceChildren(heading, ...content);
    document.title = `${title} · posetrellis`;
    heading.focus();
    return heading;
  }

  function problem(where, err) {
    where.replaceChildren(err.message || String(err));
    where.hidden = false;
  }

  function alertBox() {
    return el("p", { role: "alert", class: "problem", hidden: true });
  }

  function section(key, title, cls, ...content) {
    // a section named by its heading
    return el(
      "section",
      { "aria-labelledby": `h-${key}`, class: cls },
      el("h2", { id: `h-${key}`, text: title }),
      ...content,
    );
  }

  function dataTable(id, caption, headers, body) {
    // a table with its column headers (and a caption for screen readers, where the heading does not say it)
    return el(
      "table",
      { id },
      caption ? el("caption", { class: "visually-hidden", text: caption }) : null,
      el("thead", {}, el("tr", {}, ...headers.map((t) => el("th", { scope: "col", text: t })))),
      body,
    );
  }

  function progressBar(id, label) {
    const bar = el("progress", { id, max: 1, value: 0 });
    const text = el("span", { class: "count" });
    return { node: el("div", { class: "bar" }, el("label", { for: id, text: label }), bar, text), bar, text };
  }

  function setProgress(p, done, total) {
    p.bar.max = Math.max(total, 1);
    p.bar.value = done;
    p.text.textContent = `${done} / ${total}`;
  }

  function statusWords(job) {
    if (job.status === "failed") return "failed";
    if (job.status === "running") return `running (${job.stage})`;
    return job.status;
  }

  function downloadBlob(blob, name) {
    const url = URL.createObjectURL(blob);
    const link = el("a", { href: url, download: name, hidden: true });
    document.body.append(link);
    link.click();
    link.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60000);
  }

  // -- sign in ----------------------------------------------------------------------------------------
  function signOut(message) {
    sessionStorage.removeItem(TOKEN_KEY);
    signInPage(message);
  }

  function signInPage(message) {
    page += 1;
    nav.hidden = true;
    const input = el("input", {
      id: "token",
      type: "password",
      autocomplete: "off",
      required: true,
      spellcheck: "false",
    });
    const error = alertBox();
    const form = el(
      "form",
      { class: "card", onsubmit: (e) => submit(e) },
      el("label", { for: "token", text: "API token" }),
      input,
      el("p", { class: "hint" }, "Create one with ", el("code", { text: "posetrellis users create NAME" }), "."),
      el("button", { type: "submit", text: "Sign in" }),
      error,
    );
    show("Sign in", form);
    if (message) problem(error, new Error(message));
    input.focus();

    async function submit(event) {
      event.preventDefault();
      sessionStorage.setItem(TOKEN_KEY, input.value.trim());
      try {
        await api("/v1/jobs?limit=1");
      } catch (err) {
        if (err.status !== 401) {
          sessionStorage.removeItem(TOKEN_KEY);
          problem(error, err);
        }
        return;
      }
      const target = location.hash.startsWith("#/") && location.hash !== "#/" ? location.hash : "#/jobs";
      if (location.hash === target) route();
      else location.hash = target; // the hashchange routes
    }
  }

  // -- jobs -------------------------------------------------------------------------------------------
  function summaryCells(job) {
    const s = job.summary || {};
    return [
      num(s.mean_error_cm, 1, "cm"),
      s.missed === null || s.missed === undefined ? "—" : `${s.missed} of ${s.person_frames_truth}`,
      num(s.seconds_per_triplet, 2, "s"),
    ];
  }

  async function jobsPage() {
    const mine = page;
    const live = el("p", { id: "jobs-live", class: "visually-hidden", "aria-live": "polite" });
    const error = alertBox();
    const body = el("tbody");
    const table = dataTable(
      "jobs",
      "Your jobs, newest first",
      [
        "Job",
        "Sequence",
        "Configuration",
        "Status",
        "Progress",
        "Mean error",
        "Misses",
        "Seconds per triplet",
        "Created",
      ],
      body,
    );
    const empty = el(
      "p",
      { hidden: true },
      "No jobs yet. ",
      el("a", { href: "#/sequences", text: "Upload a sequence" }),
      " and start one.",
    );
    const more = el("button", { type: "button", hidden: true, text: "Older jobs" });
    show("Your jobs", error, live, empty, el("div", { class: "scroll" }, table), more);
    const rows = new Map();
    let names = new Map();
    let cursor = null;
    let olderShown = false;

    try {
      names = new Map((await allSequences()).map((s) => [s.id, s.name]));
    } catch (err) {
      problem(error, err);
    }

    function row(job) {
      let r = rows.get(job.id);
      if (!r) {
        const detect = progressBar(`job-${job.id}-detect`, "detect");
        const trajectory = progressBar(`job-${job.id}-trajectory`, "trajectory");
        const status = el("span", { class: "status" });
        const note = el("span", { class: "note" });
        const cells = [el("td"), el("td"), el("td")];
        r = {
          detect,
          trajectory,
          status,
          note,
          cells,
          node: el(
            "tr",
            { id: `job-row-${job.id}` },
            el("th", { scope: "row" }, el("a", { href: `#/jobs/${job.id}`, text: `Job ${job.id}` })),
            el("td", { text: names.get(job.sequence_id) || `sequence ${job.sequence_id}` }),
            el("td", { text: job.config + (job.library ? ` (${job.library})` : "") }),
            el("td", {}, status, note),
            el("td", {}, detect.node, trajectory.node),
            ...cells,
            el("td", { text: when(job.created_at) }),
          ),
        };
        rows.set(job.id, r);
      }
      setText(r.status, statusWords(job));
      r.status.dataset.status = job.status;
      setText(r.note, job.error || job.waiting || "");
      setProgress(r.detect, job.progress.detect.done, job.progress.detect.total);
      setProgress(r.trajectory, job.progress.trajectory.done, job.progress.trajectory.total);
      summaryCells(job).forEach((text, k) => {
        r.cells[k].textContent = text;
      });
      return r.node;
    }

    async function load(append) {
      const query = append && cursor ? `?limit=50&cursor=${cursor}` : "?limit=50";
      const result = await api(`/v1/jobs${query}`);
      if (!alive(mine)) return [];
      // the first page's cursor only until older pages are shown: a poll must not rewind them
      if (append || !olderShown) cursor = result.next_cursor;
      if (append) olderShown = true;
      const fresh = result.items.filter((j) => !rows.has(j.id));
      const nodes = result.items.map(row);
      if (!append) {
        // newest first: new jobs go on top, known rows are updated where they are
        for (const node of nodes.filter((n, k) => fresh.includes(result.items[k])).reverse()) body.prepend(node);
      } else {
        body.append(...nodes.filter((n, k) => fresh.includes(result.items[k])));
      }
      empty.hidden = rows.size > 0;
      table.hidden = rows.size === 0;
      more.hidden = !cursor;
      return result.items;
    }

    more.addEventListener("click", () => load(true).catch((err) => problem(error, err)));
    every(
      2000,
      async () => {
        const items = await load(false);
        const active = items.filter((j) => ACTIVE.has(j.status)).length;
        const words = active ? `${active} job(s) queued or running` : "no job is queued or running";
        setText(live, words);
        return active > 0;
      },
      error,
    );
  }

  // -- one job ----------------------------------------------------------------------------------------
  async function jobPage(id) {
    const mine = page;
    // the page's two requests go out together; the sequence's name and cameras follow the first paint
    const framesReq = api(`/v1/jobs/${id}/frames`);
    framesReq.catch(() => null);
    const error = alertBox();
    show(`Job ${id}`, error);
    let job;
    try {
      job = await api(`/v1/jobs/${id}`);
    } catch (err) {
      problem(error, err);
      return;
    }
    if (!alive(mine)) return;

    const view = {
      job,
      frames: null,
      frame: null,
      index: new Map(),
      playing: null,
      az: -60,
      el: 20,
      camera: "",
      overlayBusy: false,
      overlayWanted: null,
      overlayUrl: null,
    };

    // status and progress
    const statusLine = el("p", { id: "job-status", class: "status-line", "aria-live": "polite" });
    const stageLine = el("p", { id: "job-progress", class: "visually-hidden", "aria-live": "polite" });
    const detect = progressBar("progress-detect", "Detect (per-frame tasks)");
    const trajectory = progressBar("progress-trajectory", "Trajectory");
    const waiting = el("p", { id: "job-waiting", class: "note", hidden: true });
    const failure = el("p", { id: "job-error", role: "alert", class: "problem", hidden: true });
    const cancel = el("button", { type: "button", id: "cancel", hidden: true, text: "Cancel job" });
    const about = el(
      "p",
      { class: "about" },
      `${job.config}${job.library ? ` with library ${job.library}` : ""} on `,
      el("span", { id: "job-sequence", text: `sequence ${job.sequence_id}` }),
      job.benchmark_id
        ? el(
            "span",
            {},
            " · part of ",
            el("a", { href: `#/benchmarks/${job.benchmark_id}`, text: `benchmark ${job.benchmark_id}` }),
          )
        : null,
    );

    // summary beside the plot
    const summary = el("dl", { id: "summary" });
    const plotBox = el("div", { id: "plot", class: "plot" });
    const plotTable = el("details", { id: "plot-table" }, el("summary", { text: "The per-frame errors as a table" }));

    // downloads
    const downloadError = alertBox();
    const downloads = ["json", "trc", "bvh"].map((fmt) =>
      el("button", {
        type: "button",
        id: `download-${fmt}`,
        dataset: { format: fmt },
        text: `Download ${fmt.toUpperCase()}`,
        onclick: () => download(fmt),
      }),
    );
    const downloadNote = el("p", { class: "hint", text: "Downloads are ready when the job has succeeded." });

    // frame, 3D view and overlay
    const frameInput = el("input", { id: "frame", type: "number", step: 1, min: 0, value: 0, inputmode: "numeric" });
    const prev = el("button", { type: "button", id: "frame-prev", text: "Previous frame" });
    const next = el("button", { type: "button", id: "frame-next", text: "Next frame" });
    const play = el("button", { type: "button", id: "frame-play", "aria-pressed": "false", text: "Play" });
    const frameInfo = el("p", { id: "frame-info", class: "note" });
    const view3d = el("div", { id: "view3d", class: "view3d" });
    const turn = (daz, del) => () => {
      view.az += daz;
      view.el = Math.max(-10, Math.min(90, view.el + del));
      draw3d();
    };
    const viewButtons = el(
      "div",
      { class: "buttons" },
      el("button", { type: "button", id: "turn-left", text: "Turn left", onclick: turn(-15, 0) }),
      el("button", { type: "button", id: "turn-right", text: "Turn right", onclick: turn(15, 0) }),
      el("button", { type: "button", id: "look-higher", text: "Look from higher", onclick: turn(0, 10) }),
      el("button", { type: "button", id: "look-lower", text: "Look from lower", onclick: turn(0, -10) }),
      el("button", {
        type: "button",
        id: "view-reset",
        text: "Reset view",
        onclick: () => {
          view.az = -60;
          view.el = 20;
          draw3d();
        },
      }),
    );
    const cameraSelect = el("select", { id: "camera" }, el("option", { value: "", text: "All cameras" }));
    const overlayImg = el("img", { id: "overlay", alt: "", class: "overlay" });
    const overlayNote = el("p", { id: "overlay-note", class: "note", "aria-live": "polite" });

    main.append(
      about,
      section(
        "status",
        "Status",
        "card",
        statusLine,
        stageLine,
        detect.node,
        trajectory.node,
        waiting,
        failure,
        cancel,
      ),
      el(
        "div",
        { class: "side-by-side" },
        section("summary", "Summary", "card summary", summary),
        section("plot", "Per-frame error", "card grow", plotBox, plotTable),
      ),
      section(
        "downloads",
        "Downloads",
        "card",
        el("div", { class: "buttons" }, ...downloads),
        downloadNote,
        downloadError,
      ),
      section(
        "frame",
        "Frame",
        "card",
        el(
          "div",
          { class: "buttons" },
          el("label", { for: "frame", text: "Frame index" }),
          frameInput,
          prev,
          next,
          play,
        ),
        frameInfo,
        el(
          "div",
          { class: "side-by-side" },
          el(
            "figure",
            { class: "grow" },
            view3d,
            el("figcaption", { text: "The 3D joints at this frame, and each torso's path over the sequence" }),
            viewButtons,
          ),
          el(
            "figure",
            { class: "grow" },
            el("div", { class: "buttons" }, el("label", { for: "camera", text: "Camera" }), cameraSelect),
            overlayImg,
            overlayNote,
            el("figcaption", { text: "The on-line answers drawn on the camera images" }),
          ),
        ),
      ),
    );

    prev.addEventListener("click", () => step(-1));
    next.addEventListener("click", () => step(1));
    play.addEventListener("click", () => (view.playing ? stop() : start()));
    frameInput.addEventListener("change", () => setFrame(Number(frameInput.value), true));
    cameraSelect.addEventListener("change", () => {
      view.camera = cameraSelect.value;
      loadOverlay();
    });
    cancel.addEventListener("click", async () => {
      try {
        renderStatus(await api(`/v1/jobs/${id}/cancel`, { method: "POST" }));
      } catch (err) {
        problem(failure, err);
      }
    });
    view3d.addEventListener("keydown", (e) => {
      const keys = { ArrowLeft: [-15, 0], ArrowRight: [15, 0], ArrowUp: [0, 10], ArrowDown: [0, -10] };
      if (keys[e.key]) {
        e.preventDefault();
        turn(...keys[e.key])();
      }
    });

    function renderStatus(j) {
      view.job = j;
      setText(statusLine, `Status: ${statusWords(j)}`);
      statusLine.dataset.status = j.status;
      setProgress(detect, j.progress.detect.done, j.progress.detect.total);
      setProgress(trajectory, j.progress.trajectory.done, j.progress.trajectory.total);
      const total = Math.max(j.progress.detect.total, 1);
      const share = (d) => Math.floor((10 * d) / total) * 10;
      const words = `detect ${share(j.progress.detect.done)} %, trajectory ${share(j.progress.trajectory.done)} %`;
      setText(stageLine, words);
      waiting.hidden = !j.waiting;
      setText(waiting, j.waiting || "");
      failure.hidden = !j.error;
      setText(failure, j.error ? `The job ${j.status === "failed" ? "failed" : "stopped"}: ${j.error}` : "");
      cancel.hidden = !ACTIVE.has(j.status);
      const ready = j.status === "succeeded";
      downloads.forEach((b) => {
        b.disabled = !ready;
      });
      downloadNote.hidden = ready;
      renderSummary(j);
    }

    function renderSummary(j) {
      const s = j.summary;
      const items = [];
      const add = (term, value, key) =>
        items.push(el("dt", { text: term }), el("dd", { text: value, dataset: { key } }));
      if (!s) {
        summary.replaceChildren(
          el("p", {
            text: ACTIVE.has(j.status) ? "The summary comes when the job has finished." : "This job has no summary.",
          }),
        );
        return;
      }
      add("Mean error", num(s.mean_error_cm, 1, "cm"), "mean_error_cm");
      add("Smoothed mean error", num(s.smoothed_mean_error_cm, 1, "cm"), "smoothed_mean_error_cm");
      add("Median / 90th percentile", `${num(s.median_error_cm, 1)} / ${num(s.p90_error_cm, 1, "cm")}`, "median");
      add(
        "Under 10 cm",
        s.under_10cm === null || s.under_10cm === undefined ? "—" : `${(100 * s.under_10cm).toFixed(0)} %`,
        "under_10cm",
      );
      add(
        "Misses",
        s.missed === null || s.missed === undefined
          ? "— (no ground truth)"
          : `${s.missed} of ${s.person_frames_truth} true person-frames (${(100 * (s.miss_rate || 0)).toFixed(1)} %)`,
        "missed",
      );
      add(
        "False answers",
        s.false_answers === null || s.false_answers === undefined ? "—" : String(s.false_answers),
        "false_answers",
      );
      add("Seconds per triplet", num(s.seconds_per_triplet, 2, "s"), "seconds_per_triplet");
      add("Frames / answers", `${s.frames ?? "—"} / ${s.person_frames ?? "—"}`, "frames");
      add("Wall time", num(j.timings.wall_seconds, 1, "s"), "wall_seconds");
      summary.replaceChildren(...items);
    }

    async function download(fmt) {
      downloadError.hidden = true;
      try {
        const response = await api(`/v1/jobs/${id}/result?format=${fmt}`, { raw: true });
        downloadBlob(await response.blob(), `job-${id}.${fmt}`);
      } catch (err) {
        problem(downloadError, err);
      }
    }

    // -- per-frame data: plot, 3D view, overlay ----------------------------------------------------
    function setFrames(f) {
      view.frames = f;
      view.index = new Map(f.frames.map((x, k) => [x, k]));
      if (f.frames.length) {
        frameInput.min = f.frames[0];
        frameInput.max = f.frames[f.frames.length - 1];
      }
      if (view.frame === null || !view.index.has(view.frame)) view.frame = f.frames.length ? f.frames[0] : 0;
      frameInput.value = view.frame;
      drawPlot();
      drawTable();
      draw3d();
      describeFrame();
    }

    function step(delta) {
      const f = view.frames;
      if (!f || !f.frames.length) return;
      const k = (view.index.get(view.frame) ?? 0) + delta;
      const wrapped = view.playing
        ? (k + f.frames.length) % f.frames.length
        : Math.max(0, Math.min(f.frames.length - 1, k));
      setFrame(f.frames[wrapped], true);
    }

    function setFrame(value, overlay) {
      const f = view.frames;
      if (!f || !f.frames.length || Number.isNaN(value)) return;
      // the nearest frame of the sequence (indices need not be contiguous)
      let best = f.frames[0];
      for (const x of f.frames) if (Math.abs(x - value) < Math.abs(best - value)) best = x;
      view.frame = best;
      frameInput.value = best;
      moveCursor();
      draw3d();
      describeFrame();
      if (overlay) loadOverlay();
    }

    function start() {
      const fps = Math.min((view.frames && view.frames.fps) || 10, 25);
      play.textContent = "Pause";
      play.setAttribute("aria-pressed", "true");
      view.playing = setInterval(() => (alive(mine) ? step(1) : stop()), 1000 / fps);
    }

    function stop() {
      clearInterval(view.playing);
      view.playing = null;
      play.textContent = "Play";
      play.setAttribute("aria-pressed", "false");
    }

    function answersAt(frame) {
      const out = [];
      for (const p of view.frames ? view.frames.people : []) {
        const k = p.frames.indexOf(frame);
        if (k >= 0) out.push({ person: p, k });
      }
      return out;
    }

    function describeFrame() {
      const f = view.frames;
      if (!f) return;
      const parts = answersAt(view.frame).map(({ person, k }) => {
        const sm = person.smoothed_error_cm[k];
        return (
          `person ${person.id}: error ${num(person.error_cm[k], 1, "cm")}` +
          (sm === null ? "" : `, smoothed ${num(sm, 1, "cm")}`)
        );
      });
      const e = f.evaluated.indexOf(view.frame);
      if (e >= 0 && f.missed[e]) parts.push(`${f.missed[e]} true person(s) missed`);
      if (e >= 0 && f.false_answers[e]) parts.push(`${f.false_answers[e]} false answer(s)`);
      const time = f.fps ? ` (${(view.frame / f.fps).toFixed(2)} s)` : "";
      frameInfo.textContent = `Frame ${view.frame}${time}: ${parts.length ? parts.join("; ") : "no answer"}`;
    }

    const P = { w: 640, h: 240, left: 44, right: 12, top: 12, bottom: 30 };

    function xOf(frame) {
      const f = view.frames.frames;
      const lo = f[0];
      const hi = f[f.length - 1];
      return P.left + ((frame - lo) / Math.max(hi - lo, 1)) * (P.w - P.left - P.right);
    }

    function niceMax(v) {
      if (!(v > 0)) return 10;
      const step = 10 ** Math.floor(Math.log10(v));
      return [1, 2, 5, 10].map((m) => m * step).find((m) => m >= v);
    }

    function linePath(frames, values, yOf) {
      let d = "";
      let pen = false;
      let points = 0;
      frames.forEach((fr, k) => {
        const v = values[k];
        if (v === null || v === undefined) {
          pen = false;
          return;
        }
        d += `${pen ? "L" : "M"}${xOf(fr).toFixed(1)},${yOf(v).toFixed(1)}`;
        pen = true;
        points += 1;
      });
      return { d, points };
    }

    function drawPlot() {
      const f = view.frames;
      const people = f.people;
      const values = people.flatMap((p) => [...p.error_cm, ...p.smoothed_error_cm]).filter((v) => v !== null);
      const hasSmoothed = people.some((p) => p.smoothed_error_cm.some((v) => v !== null));
      const top = niceMax(Math.max(0, ...values));
      const yOf = (v) => P.h - P.bottom - (v / top) * (P.h - P.top - P.bottom);
      const title = values.length
        ? `Eq. 8 error per frame, cm: on-line${hasSmoothed ? " and smoothed" : ""} answers, ${people.length} person(s)`
        : "No errors to plot yet" +
          (ACTIVE.has(view.job.status)
            ? " (the answers come as the trajectory stage runs)"
            : " (no answer has an error: no ground truth, or no poses)");
      const plot = svg(
        "svg",
        { viewBox: `0 0 ${P.w} ${P.h}`, role: "img", "aria-labelledby": "plot-title", class: "chart" },
        svg("title", { id: "plot-title", text: title }),
      );
      for (let k = 0; k <= 4; k++) {
        const v = (top * k) / 4;
        plot.append(
          svg("line", { x1: P.left, x2: P.w - P.right, y1: yOf(v), y2: yOf(v), class: "grid" }),
          svg("text", {
            x: P.left - 6,
            y: yOf(v) + 4,
            class: "tick",
            "text-anchor": "end",
            text: String(+v.toFixed(1)),
          }),
        );
      }
      if (f.frames.length) {
        const lo = f.frames[0];
        const hi = f.frames[f.frames.length - 1];
        for (let k = 0; k <= 5; k++) {
          const fr = Math.round(lo + ((hi - lo) * k) / 5);
          plot.append(
            svg("text", {
              x: xOf(fr),
              y: P.h - P.bottom + 16,
              class: "tick",
              "text-anchor": "middle",
              text: String(fr),
            }),
          );
        }
      }
      plot.append(
        svg("text", { x: P.w - P.right, y: P.h - 2, class: "tick", "text-anchor": "end", text: "frame" }),
        svg("text", { x: 4, y: P.top, class: "tick", text: "cm" }),
      );
      f.evaluated.forEach((fr, k) => {
        if (f.missed[k] > 0) {
          plot.append(
            svg("line", { x1: xOf(fr), x2: xOf(fr), y1: P.h - P.bottom, y2: P.h - P.bottom - 6, class: "miss" }),
          );
        }
      });
      const legend = el("ul", { class: "legend" });
      people.forEach((p, n) => {
        const colour = PERSON_COLOURS[p.id % PERSON_COLOURS.length];
        const online = linePath(p.frames, p.error_cm, yOf);
        const smooth = linePath(p.frames, p.smoothed_error_cm, yOf);
        plot.append(
          svg("path", {
            d: online.d,
            stroke: colour,
            class: "series online",
            dataset: { series: "online", person: p.id, points: online.points },
          }),
        );
        if (smooth.points) {
          plot.append(
            svg("path", {
              d: smooth.d,
              stroke: colour,
              class: "series smoothed",
              dataset: { series: "smoothed", person: p.id, points: smooth.points },
            }),
          );
        }
        legend.append(
          el(
            "li",
            {},
            el("span", { class: "swatch", dataset: { colour: n } }),
            `person ${p.id}: on-line (solid)` + (smooth.points ? ", smoothed (dashed)" : ""),
          ),
        );
        legend.lastChild.firstChild.style.background = colour;
      });
      if (!hasSmoothed && people.length)
        legend.append(el("li", { text: "no smoothed answers (this configuration has none, or not yet)" }));
      if (f.evaluated.length) legend.append(el("li", {}, el("span", { class: "swatch miss" }), "a true person missed"));
      const cursor = svg("line", { id: "plot-cursor", y1: P.top, y2: P.h - P.bottom, class: "cursor" });
      plot.append(cursor);
      plot.addEventListener("click", (e) => {
        // a convenience for the mouse; the frame field and buttons do the same
        const box = plot.getBoundingClientRect();
        const x = ((e.clientX - box.left) / box.width) * P.w;
        const fr = f.frames;
        setFrame(fr[0] + ((x - P.left) / (P.w - P.left - P.right)) * (fr[fr.length - 1] - fr[0]), true);
      });
      plotBox.replaceChildren(plot, legend);
      moveCursor();
    }

    function moveCursor() {
      const cursor = document.getElementById("plot-cursor");
      if (!cursor || !view.frames || !view.frames.frames.length) return;
      cursor.setAttribute("x1", xOf(view.frame));
      cursor.setAttribute("x2", xOf(view.frame));
    }

    function drawTable() {
      // built when opened: a 600-frame table is not needed to show the page
      const f = view.frames;
      const fill = () => {
        if (!plotTable.open) return;
        const head = el(
          "tr",
          {},
          el("th", { scope: "col", text: "Frame" }),
          ...f.people.flatMap((p) => [
            el("th", { scope: "col", text: `person ${p.id} on-line, cm` }),
            el("th", { scope: "col", text: `person ${p.id} smoothed, cm` }),
          ]),
        );
        const rowsOut = f.frames.map((fr) =>
          el(
            "tr",
            {},
            el("th", { scope: "row", text: String(fr) }),
            ...f.people.flatMap((p) => {
              const k = p.frames.indexOf(fr);
              return [
                el("td", { text: k < 0 ? "—" : num(p.error_cm[k], 1) }),
                el("td", { text: k < 0 ? "—" : num(p.smoothed_error_cm[k], 1) }),
              ];
            }),
          ),
        );
        plotTable.replaceChildren(
          plotTable.firstChild,
          el("div", { class: "scroll tall" }, el("table", {}, el("thead", {}, head), el("tbody", {}, ...rowsOut))),
        );
      };
      plotTable.ontoggle = fill;
      fill();
    }

    function draw3d() {
      const f = view.frames;
      if (!f) return;
      const names = f.joint_names;
      const at = Object.fromEntries(names.map((n, k) => [n, k]));
      const all = f.people.flatMap((p) => p.root);
      const cx = all.length ? all.reduce((a, r) => a + r[0], 0) / all.length : 0;
      const cy = all.length ? all.reduce((a, r) => a + r[1], 0) / all.length : 0;
      let radius = 1.5;
      for (const r of all) radius = Math.max(radius, Math.hypot(r[0] - cx, r[1] - cy) + 0.8);
      const a = (view.az * Math.PI) / 180;
      const e = (view.el * Math.PI) / 180;
      const size = 320;
      const scale = size / 2 / (radius * 1.1);
      const project = (x, y, z) => {
        const dx = x - cx;
        const dy = y - cy;
        const xr = Math.cos(a) * dx + Math.sin(a) * dy;
        const yr = -Math.sin(a) * dx + Math.cos(a) * dy;
        const up = (z - 1.0) * Math.cos(e) + yr * Math.sin(e);
        return [size / 2 + scale * xr, size / 2 - scale * up];
      };
      const fig = svg(
        "svg",
        { viewBox: `0 0 ${size} ${size}`, role: "img", "aria-labelledby": "view3d-title", class: "chart square" },
        svg("title", {
          id: "view3d-title",
          text: `3D joints at frame ${view.frame}, seen from ${Math.round(((view.az % 360) + 360) % 360)}° around and ${view.el}° above`,
        }),
      );
      const g0 = Math.floor(cx - radius);
      const g1 = Math.ceil(cx + radius);
      const h0 = Math.floor(cy - radius);
      const h1 = Math.ceil(cy + radius);
      for (let x = g0; x <= g1; x++) fig.append(line(project(x, h0, 0), project(x, h1, 0), "grid"));
      for (let y = h0; y <= h1; y++) fig.append(line(project(g0, y, 0), project(g1, y, 0), "grid"));
      const axis = project(g0, h0, 0);
      fig.append(
        line(axis, project(g0 + 1, h0, 0), "axis x"),
        line(axis, project(g0, h0 + 1, 0), "axis y"),
        line(axis, project(g0, h0, 1), "axis z"),
      );
      for (const p of f.people) {
        const colour = PERSON_COLOURS[p.id % PERSON_COLOURS.length];
        const trail = p.root
          .map((r) =>
            project(r[0], r[1], 0)
              .map((v) => v.toFixed(1))
              .join(","),
          )
          .join(" ");
        fig.append(svg("polyline", { points: trail, stroke: colour, class: "trail" }));
        const k = p.frames.indexOf(view.frame);
        if (k < 0 || !p.joints[k]) continue;
        const j = p.joints[k];
        const pt = (name) => project(j[3 * at[name]], j[3 * at[name] + 1], j[3 * at[name] + 2]);
        const bones = svg("g", { class: "skeleton", stroke: colour, dataset: { person: p.id } });
        for (const [u, v] of BONES) bones.append(line(pt(u), pt(v), "bone"));
        for (const name of names) {
          const [x, y] = pt(name);
          bones.append(svg("circle", { cx: x.toFixed(1), cy: y.toFixed(1), r: name === "head" ? 6 : 3, fill: colour }));
        }
        fig.append(bones);
      }
      view3d.replaceChildren(fig);
      view3d.tabIndex = 0;
      view3d.setAttribute("aria-label", "3D view: the arrow keys turn it, as do the buttons below");
    }

    function line([x1, y1], [x2, y2], cls) {
      return svg("line", { x1: x1.toFixed(1), y1: y1.toFixed(1), x2: x2.toFixed(1), y2: y2.toFixed(1), class: cls });
    }

    async function loadOverlay() {
      if (!view.frames || !view.frames.frames.length) return;
      const wanted = `${view.frame}|${view.camera}`;
      if (view.overlayBusy) {
        view.overlayWanted = wanted;
        return;
      }
      view.overlayBusy = true;
      view.overlayWanted = null;
      overlayImg.setAttribute("aria-busy", "true");
      const [frame, camera] = [view.frame, view.camera];
      try {
        const query = `frame=${frame}` + (camera ? `&camera=${encodeURIComponent(camera)}` : "");
        const response = await api(`/v1/jobs/${id}/overlay?${query}`, { raw: true });
        const url = URL.createObjectURL(await response.blob());
        if (view.overlayUrl) URL.revokeObjectURL(view.overlayUrl);
        view.overlayUrl = url;
        overlayImg.src = url;
        overlayImg.alt = `The model drawn on ${camera || "every camera"} at frame ${frame}`;
        overlayImg.dataset.frame = frame;
        overlayImg.dataset.camera = camera;
        overlayNote.textContent = "";
        if (!view.overlayShown) {
          view.overlayShown = true;
          overlayImg.addEventListener("load", () => performance.mark("posetrellis:overlay-ready"), { once: true });
        }
      } catch (err) {
        overlayNote.textContent = `No overlay: ${err.message}`;
      } finally {
        view.overlayBusy = false;
        overlayImg.removeAttribute("aria-busy");
        if (alive(mine) && view.overlayWanted && view.overlayWanted !== `${frame}|${camera}`) loadOverlay();
      }
    }

    // -- first paint, then live updates -----------------------------------------------------------
    renderStatus(job);
    try {
      setFrames(await framesReq);
    } catch (err) {
      problem(error, err);
    }
    performance.mark("posetrellis:job-ready");
    document.body.dataset.ready = `job-${id}`;
    loadOverlay();
    api(`/v1/sequences/${job.sequence_id}`)
      .then((seq) => {
        if (!alive(mine)) return;
        setText(
          about.querySelector("#job-sequence"),
          `${seq.name} (${seq.cameras.length} cameras, ${seq.frames} frames, ${seq.fps} fps)`,
        );
        cameraSelect.append(...seq.cameras.map((c) => el("option", { value: c, text: c })));
      })
      .catch((err) => problem(error, err));

    let tracked = job.progress.trajectory.done;
    let lastFrames = performance.now();
    if (ACTIVE.has(job.status)) {
      every(
        1000,
        async () => {
          const j = await api(`/v1/jobs/${id}`);
          if (!alive(mine)) return false;
          renderStatus(j);
          const finished = !ACTIVE.has(j.status);
          const moved = j.progress.trajectory.done !== tracked;
          // the answers stored so far, at most every 2 s while the trajectory stage runs, and once at the end
          if (finished || (moved && performance.now() - lastFrames > 2000)) {
            tracked = j.progress.trajectory.done;
            lastFrames = performance.now();
            setFrames(await api(`/v1/jobs/${id}/frames`));
            if (finished) loadOverlay();
          }
          return !finished;
        },
        error,
      );
    }
  }

  // -- sequences --------------------------------------------------------------------------------------
  async function sequencesPage() {
    const mine = page;
    const error = alertBox();
    const file = el("input", { id: "archive", type: "file", accept: ".zip,.tar.gz,.tgz", required: true });
    const uploadBar = el("progress", { id: "upload-progress", max: 1, value: 0, hidden: true });
    const uploadStatus = el("p", { id: "upload-status", "aria-live": "polite" });
    const uploadError = alertBox();
    const uploadForm = el(
      "form",
      { id: "upload", class: "card" },
      el("h2", { text: "Upload a sequence" }),
      el("label", { for: "archive", text: "Sequence archive (.zip or .tar.gz of a sequence folder)" }),
      file,
      el("button", { type: "submit", text: "Upload" }),
      uploadBar,
      uploadStatus,
      uploadError,
    );

    const seqSelect = el("select", { id: "job-sequence", required: true });
    const configSelect = el("select", { id: "job-config", required: true });
    const librarySelect = el(
      "select",
      { id: "job-library" },
      el("option", { value: "", text: "the server's default" }),
    );
    const overrides = el("textarea", {
      id: "job-overrides",
      rows: 3,
      spellcheck: "false",
      placeholder: '{"verify": {"keep": 30}}',
    });
    const chunk = el("input", { id: "job-chunk", type: "number", min: 1, step: 1, inputmode: "numeric" });
    const seed = el("input", { id: "job-seed", type: "number", min: 0, step: 1, value: 0, inputmode: "numeric" });
    const jobError = alertBox();
    const jobForm = el(
      "form",
      { id: "new-job", class: "card" },
      el("h2", { text: "Start a job" }),
      el(
        "div",
        { class: "fields" },
        ...[
          ["Sequence", seqSelect],
          ["Configuration", configSelect],
          ["Library", librarySelect],
          ["Overrides (JSON, optional)", overrides],
          ["Frames per task (optional)", chunk],
          ["Seed", seed],
        ].flatMap(([text, field]) => [el("label", { for: field.id, text }), field]),
      ),
      el("button", { type: "submit", text: "Start job" }),
      jobError,
    );

    const body = el("tbody");
    const table = dataTable(
      "sequences",
      "Your sequences, newest first",
      ["Sequence", "Frames", "Cameras", "Frame rate", "Ground truth", "Size", "Uploaded", ""],
      body,
    );
    const empty = el("p", { text: "No sequences yet: upload one above.", hidden: true });
    show(
      "Sequences",
      error,
      el("div", { class: "side-by-side" }, uploadForm, jobForm),
      empty,
      el("div", { class: "scroll" }, table),
    );

    configSelect.addEventListener("change", () => {
      librarySelect.disabled = configSelect.value === "track-only";
    });

    async function refresh(selected) {
      const items = await allSequences();
      if (!alive(mine)) return;
      body.replaceChildren(
        ...items.map((s) =>
          el(
            "tr",
            {},
            el("th", { scope: "row", text: s.name }),
            el("td", { text: s.frames }),
            el("td", { text: s.cameras.join(", ") }),
            el("td", { text: `${s.fps} fps` }),
            el("td", { text: s.has_groundtruth ? "yes" : "no" }),
            el("td", { text: mb(s.size_bytes) }),
            el("td", { text: when(s.created_at) }),
            el(
              "td",
              {},
              el("button", {
                type: "button",
                text: `Start a job on ${s.name}`,
                class: "small",
                onclick: () => {
                  seqSelect.value = String(s.id);
                  configSelect.focus();
                },
              }),
            ),
          ),
        ),
      );
      empty.hidden = items.length > 0;
      table.hidden = items.length === 0;
      seqSelect.replaceChildren(
        ...items.map((s) => el("option", { value: s.id, text: `${s.name} (${s.frames} frames, id ${s.id})` })),
      );
      if (selected) seqSelect.value = String(selected);
    }

    uploadForm.addEventListener("submit", (event) => {
      event.preventDefault();
      uploadError.hidden = true;
      const chosen = file.files[0];
      if (!chosen) return;
      const data = new FormData();
      data.append("file", chosen, chosen.name);
      // XMLHttpRequest, not fetch: it reports the upload's progress
      const xhr = new XMLHttpRequest();
      xhr.open("POST", "/v1/sequences");
      xhr.setRequestHeader("Authorization", `Bearer ${token()}`);
      xhr.responseType = "json";
      uploadBar.hidden = false;
      uploadBar.value = 0;
      uploadStatus.textContent = `Uploading ${chosen.name} (${mb(chosen.size)})…`;
      xhr.upload.addEventListener("progress", (e) => {
        if (e.lengthComputable) {
          uploadBar.max = e.total;
          uploadBar.value = e.loaded;
        }
        if (e.lengthComputable && e.loaded === e.total)
          uploadStatus.textContent = `Checking every frame of ${chosen.name}…`;
      });
      xhr.addEventListener("load", async () => {
        uploadBar.hidden = true;
        const doc = xhr.response || {};
        if (xhr.status === 401) {
          signOut(`Your token was refused: ${detailText(doc.detail, "")}`);
          return;
        }
        if (xhr.status !== 201) {
          uploadStatus.textContent = "";
          problem(uploadError, new Error(`The upload was refused: ${detailText(doc.detail, xhr.statusText)}`));
          return;
        }
        uploadStatus.textContent = `Uploaded ${doc.name}: ${doc.cameras.length} cameras, ${doc.frames} frames (id ${doc.id}).`;
        file.value = "";
        await refresh(doc.id).catch((err) => problem(error, err));
      });
      xhr.addEventListener("error", () => {
        uploadBar.hidden = true;
        uploadStatus.textContent = "";
        problem(uploadError, new Error("The upload did not reach the server."));
      });
      xhr.send(data);
    });

    jobForm.addEventListener("submit", async (event) => {
      event.preventDefault();
      jobError.hidden = true;
      const body = { sequence_id: Number(seqSelect.value), config: configSelect.value, seed: Number(seed.value || 0) };
      if (librarySelect.value && configSelect.value !== "track-only") body.library = librarySelect.value;
      if (chunk.value) body.chunk_size = Number(chunk.value);
      if (overrides.value.trim()) {
        try {
          body.overrides = JSON.parse(overrides.value);
        } catch (err) {
          problem(jobError, new Error(`The overrides are not JSON: ${err.message}`));
          overrides.focus();
          return;
        }
      }
      await create("/v1/jobs", body, "#/jobs", "job", jobError);
    });

    try {
      const [configs, libraries] = await Promise.all([configNames(), api("/v1/libraries")]);
      if (!alive(mine)) return;
      configSelect.replaceChildren(...configs.map((c) => el("option", { value: c, text: c })));
      for (const lib of libraries.items) {
        librarySelect.append(
          el("option", {
            value: lib.name,
            text: `${lib.name} (${lib.poses} poses${lib.default ? ", the default" : ""})`,
          }),
        );
      }
      await refresh(null);
    } catch (err) {
      problem(error, err);
    }
  }

  // -- benchmarks -------------------------------------------------------------------------------------
  async function benchmarksPage() {
    const mine = page;
    const error = alertBox();
    const body = el("tbody");
    const table = dataTable(
      "benchmarks",
      "Your benchmarks, newest first",
      ["Benchmark", "Configurations", "Progress", "Failed", "Created"],
      body,
    );
    const empty = el("p", { text: "No benchmarks yet.", hidden: true });
    const name = el("input", { id: "bench-name", value: "benchmark", required: true, maxlength: 200 });
    const seqBox = el("fieldset", {}, el("legend", { text: "Sequences" }));
    const cfgBox = el("fieldset", {}, el("legend", { text: "Configurations" }));
    const librarySelect = el(
      "select",
      { id: "bench-library" },
      el("option", { value: "", text: "the server's default" }),
    );
    const formError = alertBox();
    const form = el(
      "form",
      { id: "new-benchmark", class: "card" },
      el("h2", { text: "Start a benchmark" }),
      el("p", {
        class: "hint",
        text: "One job per sequence and configuration; the table is Table 1 of the paper over them.",
      }),
      el("label", { for: "bench-name", text: "Name" }),
      name,
      seqBox,
      cfgBox,
      el("label", { for: "bench-library", text: "Library" }),
      librarySelect,
      el("button", { type: "submit", text: "Start benchmark" }),
      formError,
    );
    show("Benchmarks", error, empty, el("div", { class: "scroll" }, table), form);

    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      formError.hidden = true;
      const checked = (box) => [...box.querySelectorAll("input:checked")].map((i) => i.value);
      const req = { name: name.value, sequence_ids: checked(seqBox).map(Number), configs: checked(cfgBox) };
      if (librarySelect.value) req.library = librarySelect.value;
      await create("/v1/benchmarks", req, "#/benchmarks", "benchmark", formError);
    });

    try {
      const [configs, libraries, sequences] = await Promise.all([configNames(), api("/v1/libraries"), allSequences()]);
      if (!alive(mine)) return;
      const box = (where, prefix, value, text) => {
        const id = `${prefix}-${value}`;
        where.append(
          el("div", { class: "check" }, el("input", { type: "checkbox", id, value }), el("label", { for: id, text })),
        );
      };
      sequences.forEach((s) => box(seqBox, "bench-seq", s.id, `${s.name} (id ${s.id})`));
      configs.forEach((c) => box(cfgBox, "bench-config", c, c));
      libraries.items.forEach((lib) => librarySelect.append(el("option", { value: lib.name, text: lib.name })));
    } catch (err) {
      problem(error, err);
    }

    every(
      3000,
      async () => {
        const result = await api("/v1/benchmarks?limit=100");
        if (!alive(mine)) return false;
        body.replaceChildren(
          ...result.items.map((b) => {
            const bar = progressBar(`bench-${b.id}-done`, "succeeded");
            setProgress(bar, b.done, b.total);
            return el(
              "tr",
              {},
              el("th", { scope: "row" }, el("a", { href: `#/benchmarks/${b.id}`, text: `${b.name} (${b.id})` })),
              el("td", { text: b.configs.join(", ") }),
              el("td", {}, bar.node),
              el("td", { text: b.failed }),
              el("td", { text: when(b.created_at) }),
            );
          }),
        );
        empty.hidden = result.items.length > 0;
        table.hidden = result.items.length === 0;
        return result.items.some((b) => b.done + b.failed < b.total);
      },
      error,
    );
  }

  async function benchmarkPage(id) {
    const mine = page;
    const error = alertBox();
    const live = el("p", { id: "bench-status", "aria-live": "polite" });
    const bar = progressBar("bench-progress", "Jobs succeeded");
    const tableBox = el("div", { class: "scroll", id: "table1" });
    const jobsBox = el("div", { class: "scroll", id: "bench-jobs" });
    show(
      `Benchmark ${id}`,
      error,
      el("section", { class: "card" }, live, bar.node),
      section("table", "Table 1", null, tableBox),
      section("bjobs", "Jobs", null, jobsBox),
    );
    const names = new Map((await allSequences().catch(() => [])).map((s) => [s.id, s.name]));
    const cols = [
      ["config", "Configuration"],
      ["sequence", "Sequence"],
      ["status", "Status"],
      ["mean_cm", "Mean, cm"],
      ["std_cm", "Std, cm"],
      ["median_cm", "Median, cm"],
      ["p90_cm", "90th percentile, cm"],
      ["under_10cm", "Under 10 cm"],
      ["seconds_per_triplet", "Seconds per triplet"],
      ["reason", "Why not"],
    ];
    const cell = (row, key) => {
      const v = row[key];
      if (typeof v === "number")
        return key === "under_10cm" ? `${(100 * v).toFixed(0)} %` : v.toFixed(key === "seconds_per_triplet" ? 2 : 1);
      return v === null || v === undefined ? "—" : String(v);
    };
    every(
      2000,
      async () => {
        const b = await api(`/v1/benchmarks/${id}`);
        if (!alive(mine)) return false;
        main.querySelector("h1").textContent = `Benchmark ${b.name} (${b.id})`;
        setProgress(bar, b.done, b.total);
        const active = b.jobs.filter((j) => ACTIVE.has(j.status)).length;
        const failed = b.jobs.filter((j) => j.status === "failed").length;
        const words = `${b.done} of ${b.total} jobs succeeded, ${failed} failed, ${active} queued or running`;
        setText(live, words);
        tableBox.replaceChildren(
          dataTable(
            "table1-rows",
            null,
            cols.map(([, t]) => t),
            el(
              "tbody",
              {},
              ...b.table.map((row) =>
                el(
                  "tr",
                  { class: row.sequence === "all" ? "pooled" : null },
                  ...cols.map(([key]) => el("td", { text: cell(row, key) })),
                ),
              ),
            ),
          ),
        );
        jobsBox.replaceChildren(
          dataTable(
            null,
            null,
            ["Job", "Sequence", "Configuration", "Status", "Mean error", "Misses", "Seconds per triplet"],
            el(
              "tbody",
              {},
              ...b.jobs.map((j) =>
                el(
                  "tr",
                  {},
                  el("th", { scope: "row" }, el("a", { href: `#/jobs/${j.id}`, text: `Job ${j.id}` })),
                  el("td", { text: names.get(j.sequence_id) || String(j.sequence_id) }),
                  el("td", { text: j.config }),
                  el("td", { text: statusWords(j) + (j.error ? `: ${j.error}` : "") }),
                  ...summaryCells(j).map((t) => el("td", { text: t })),
                ),
              ),
            ),
          ),
        );
        return active > 0;
      },
      error,
    );
  }

  // -- routing ----------------------------------------------------------------------------------------
  const ROUTES = [
    [/^#?\/?$/, jobsPage],
    [/^#\/jobs$/, jobsPage],
    [/^#\/jobs\/(\d+)$/, jobPage],
    [/^#\/sequences$/, sequencesPage],
    [/^#\/benchmarks$/, benchmarksPage],
    [/^#\/benchmarks\/(\d+)$/, benchmarkPage],
  ];

  function route() {
    if (!token()) {
      signInPage();
      return;
    }
    page += 1;
    nav.hidden = false;
    const hash = location.hash;
    for (const link of nav.querySelectorAll("a")) {
      const current =
        hash.startsWith(link.getAttribute("href")) ||
        (!hash.startsWith("#/") && link.getAttribute("href") === "#/jobs");
      if (current) link.setAttribute("aria-current", "page");
      else link.removeAttribute("aria-current");
    }
    for (const [pattern, render] of ROUTES) {
      const match = pattern.exec(hash);
      if (match) {
        render(...match.slice(1).map(Number));
        return;
      }
    }
    show("Not found", el("p", {}, "No such page. ", el("a", { href: "#/jobs", text: "Your jobs" })));
  }

  document.getElementById("sign-out").addEventListener("click", () => signOut());
  window.addEventListener("hashchange", route);
  route();
})();
