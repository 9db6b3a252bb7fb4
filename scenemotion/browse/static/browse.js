// scenemotion dataset browser: the list (tree, filters, sortable paged table) and the 3D player.
// Inlined into OUT/index.html by scenemotion/browse/page.py; the data is the JSON in #sm-data and three.js
// comes from the vendored classic script (window.SMThree), so the page also works from file://.
"use strict";
document.addEventListener("DOMContentLoaded", function () { // after the deferred viewer script has run
  performance.mark("sm-start");
  const D = JSON.parse(document.getElementById("sm-data").textContent);
  performance.mark("sm-data");
  const F = Object.fromEntries(D.fields.map((name, i) => [name, i]));
  const M0 = D.fields.length; // metric values start here in each row
  const PAGE = 100;
  const $ = (id) => document.getElementById(id);
  const el = (tag, attrs, text) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) if (v !== null && v !== undefined) e.setAttribute(k, v);
    if (text !== undefined && text !== null) e.textContent = text;
    return e;
  };
  const seqOf = (r) => D.scenes[r[F.scene]].sequences[r[F.sequence]];
  const actionsOf = (r) => seqOf(r).actions;
  const state = { scene: null, seq: null, action: "", status: "", metric: "", op: "ge", value: null,
                  sort: null, dir: 1, page: 0, selected: null,
                  columns: D.default_metrics.length ? D.default_metrics.slice() : D.metrics.slice(0, 8) };

  // ---- summary, tree and filter widgets -------------------------------------------------------
  const s = D.summary;
  $("summary").textContent = `${s.scenes} scenes · ${s.sequences} sequences · ${s.samples} samples` +
    (s.failed ? ` · ${s.failed} failed` : "") + (s.earlier ? ` · ${s.earlier} from earlier runs` : "");
  const counts = new Map();
  for (const r of D.rows) {
    const k = r[F.scene] + "/" + r[F.sequence];
    counts.set(k, (counts.get(k) || 0) + (r[F.status] === "failed" ? 0 : 1));
    counts.set(r[F.scene], (counts.get(r[F.scene]) || 0) + (r[F.status] === "failed" ? 0 : 1));
  }

  function renderTree() {
    const root = el("ul");
    const all = el("a", { href: "#", "data-scene": "" }, `all scenes (${s.samples})`);
    if (state.scene === null) all.classList.add("current");
    root.appendChild(el("li")).appendChild(all);
    D.scenes.forEach((sc, si) => {
      const li = root.appendChild(el("li"));
      const a = li.appendChild(el("a", { href: "#", "data-scene": si, title: sc.error || sc.id }));
      a.appendChild(el("span", { class: "dot " + (sc.status || "") }));
      a.appendChild(document.createTextNode(sc.id + " "));
      a.appendChild(el("span", { class: "n" }, `(${counts.get(si) || 0})`));
      if (state.scene === si && state.seq === null) a.classList.add("current");
      if (state.scene !== si) return;
      const ul = li.appendChild(el("ul"));
      sc.sequences.forEach((q, qi) => {
        const b = ul.appendChild(el("li")).appendChild(el("a", { href: "#", "data-scene": si, "data-seq": qi,
                                                                   title: q.error || q.id }));
        b.appendChild(el("span", { class: "dot " + (q.status || "") }));
        b.appendChild(document.createTextNode(q.id + " "));
        b.appendChild(el("span", { class: "n" }, `(${counts.get(si + "/" + qi) || 0})`));
        if (state.seq === qi) b.classList.add("current");
      });
    });
    $("tree").replaceChildren(root);
  }
  $("tree").addEventListener("click", (ev) => {
    const a = ev.target.closest("a");
    if (!a) return;
    ev.preventDefault();
    state.scene = a.dataset.scene === "" ? null : Number(a.dataset.scene);
    state.seq = a.dataset.seq === undefined ? null : Number(a.dataset.seq);
    state.page = 0;
    renderTree();
    renderTable();
  });

  const actions = [...new Set(D.scenes.flatMap((sc) => sc.sequences.flatMap((q) => q.actions)))].sort();
  for (const a of actions) $("f-action").appendChild(el("option", { value: a }, a));
  $("f-metric").appendChild(el("option", { value: "" }, "(none)"));
  for (const m of D.metrics) $("f-metric").appendChild(el("option", { value: m }, m));
  for (const m of D.metrics) {
    const label = $("column-list").appendChild(el("label"));
    const box = label.appendChild(el("input", { type: "checkbox", value: m }));
    box.checked = state.columns.includes(m);
    label.appendChild(document.createTextNode(" " + m));
  }
  $("column-list").addEventListener("change", () => {
    state.columns = D.metrics.filter((m) => $("column-list").querySelector(`input[value="${CSS.escape(m)}"]`).checked);
    renderTable();
  });
  const onFilter = () => {
    state.action = $("f-action").value;
    state.status = $("f-status").value;
    state.metric = $("f-metric").value;
    state.op = $("f-op").value;
    const v = $("f-value").value.trim();
    state.value = v === "" || !Number.isFinite(Number(v)) ? null : Number(v);
    state.page = 0;
    renderTable();
  };
  for (const id of ["f-action", "f-status", "f-metric", "f-op"]) $(id).addEventListener("change", onFilter);
  $("f-value").addEventListener("input", onFilter);
  $("prev").addEventListener("click", () => { state.page -= 1; renderTable(); });
  $("next").addEventListener("click", () => { state.page += 1; renderTable(); });

  // ---- filtering, sorting, the table -----------------------------------------------------------
  function visibleRows() {
    const mi = state.metric ? M0 + D.metrics.indexOf(state.metric) : -1;
    const out = [];
    D.rows.forEach((r, i) => {
      if (state.scene !== null && r[F.scene] !== state.scene) return;
      if (state.seq !== null && r[F.sequence] !== state.seq) return;
      if (state.status && r[F.status] !== state.status) return;
      if (state.action && !actionsOf(r).includes(state.action)) return;
      if (mi >= 0 && state.value !== null) {
        const v = r[mi];
        if (v === null || v === undefined) return;
        if (state.op === "ge" ? v < state.value : v > state.value) return;
      }
      out.push(i);
    });
    if (state.sort) {
      const key = sortKey(state.sort);
      out.sort((a, b) => {
        const x = key(D.rows[a]), y = key(D.rows[b]);
        const xn = x === null || x === undefined, yn = y === null || y === undefined;
        if (xn || yn) return xn && yn ? a - b : xn ? 1 : -1; // missing values last, either direction
        const c = typeof x === "number" && typeof y === "number" ? x - y : String(x).localeCompare(String(y));
        return c !== 0 ? c * state.dir : a - b;
      });
    }
    return out;
  }
  function sortKey(col) {
    if (col === "scene") return (r) => D.scenes[r[F.scene]].id;
    if (col === "sequence") return (r) => seqOf(r).id;
    if (col === "actions") return (r) => actionsOf(r).join(",");
    if (col === "sample" || col === "status") return (r) => r[F[col]];
    const mi = M0 + D.metrics.indexOf(col.slice(2));
    return (r) => r[mi];
  }
  const fmt = (v) => {
    if (v === null || v === undefined) return "–";
    if (Number.isInteger(v)) return String(v);
    const a = Math.abs(v);
    return v.toFixed(a >= 100 ? 1 : a >= 1 ? 3 : 4);
  };

  function renderTable() {
    const cols = [["preview", null], ["scene", "scene"], ["sequence", "sequence"], ["sample", "sample"],
                  ["actions", "actions"], ["status", "status"], ...state.columns.map((m) => [m, "m:" + m])];
    const head = el("tr");
    for (const [label, key] of cols) {
      const th = head.appendChild(el("th", { "data-sort": key, scope: "col" }, label));
      if (key && state.sort === key) th.setAttribute("aria-sort", state.dir > 0 ? "ascending" : "descending");
    }
    $("rows").tHead.replaceChildren(head);
    const view = visibleRows();
    const pages = Math.max(1, Math.ceil(view.length / PAGE));
    state.page = Math.min(Math.max(0, state.page), pages - 1);
    const body = document.createDocumentFragment();
    for (const i of view.slice(state.page * PAGE, (state.page + 1) * PAGE)) {
      const r = D.rows[i];
      const tr = el("tr", { "data-row": i, "data-status": r[F.status] });
      if (i === state.selected) tr.classList.add("selected");
      const pic = tr.appendChild(el("td"));
      if (r[F.preview]) pic.appendChild(el("img", { src: r[F.preview], loading: "lazy", alt: "" }));
      tr.appendChild(el("td", {}, D.scenes[r[F.scene]].id));
      tr.appendChild(el("td", {}, seqOf(r).id));
      tr.appendChild(el("td", { class: "num" }, r[F.sample] === null ? "–" : r[F.sample]));
      tr.appendChild(el("td", {}, actionsOf(r).join(" → ")));
      tr.appendChild(el("td", { class: "status " + r[F.status], title: r[F.error] }, r[F.status]));
      if (r[F.status] === "failed") {
        const cell = tr.appendChild(el("td", { colspan: Math.max(1, state.columns.length) }));
        cell.appendChild(el("div", { class: "error cell-error" }, r[F.error])); // wraps in view, not across columns
      } else {
        for (const m of state.columns) tr.appendChild(el("td", { class: "num" }, fmt(r[M0 + D.metrics.indexOf(m)])));
      }
      body.appendChild(tr);
    }
    $("rows").tBodies[0].replaceChildren(body);
    const first = view.length ? state.page * PAGE + 1 : 0;
    $("count").textContent = `${view.length} rows` + (view.length > PAGE ?
      ` · showing ${first}–${Math.min(view.length, (state.page + 1) * PAGE)}` : "");
    $("page").textContent = `page ${state.page + 1} of ${pages}`;
    $("prev").disabled = state.page === 0;
    $("next").disabled = state.page >= pages - 1;
  }
  $("rows").tHead.addEventListener("click", (ev) => {
    const th = ev.target.closest("th");
    if (!th || !th.dataset.sort) return;
    const key = th.dataset.sort;
    state.dir = state.sort === key ? -state.dir : 1;
    state.sort = key;
    renderTable();
  });
  $("rows").tBodies[0].addEventListener("click", (ev) => {
    const tr = ev.target.closest("tr");
    if (tr) select(Number(tr.dataset.row), true);
  });

  // ---- the selected sample: details and the 3D player --------------------------------------------
  function select(i, push) {
    state.selected = i;
    const r = D.rows[i];
    for (const tr of $("rows").tBodies[0].rows) tr.classList.toggle("selected", Number(tr.dataset.row) === i);
    const name = `${D.scenes[r[F.scene]].id} / ${seqOf(r).id}` +
      (r[F.sample] === null ? "" : ` / sample ${r[F.sample]}`);
    $("d-title").textContent = name;
    $("d-error").textContent = r[F.error] || "";
    if (r[F.preview]) $("d-preview").setAttribute("src", r[F.preview]); else $("d-preview").removeAttribute("src");
    const dl = $("d-metrics");
    dl.replaceChildren();
    if (r[F.seed] !== null) { dl.appendChild(el("dt", {}, "seed")); dl.appendChild(el("dd", {}, r[F.seed])); }
    D.metrics.forEach((m, k) => {
      if (r[M0 + k] === null || r[M0 + k] === undefined) return;
      dl.appendChild(el("dt", {}, m));
      dl.appendChild(el("dd", {}, fmt(r[M0 + k])));
    });
    if (push && r[F.folder]) history.replaceState(null, "", "#sample=" + encodeURIComponent(r[F.folder]));
    if (player) player.show(r[F.glb], D.scenes[r[F.scene]].room);
  }

  let player = null; // made after the first table render: WebGL start-up can take a while in software GL

  function makePlayer() {
    const T = window.SMThree;
    const box = $("player"), note = $("player-note"), canvas = $("canvas");
    const say = (text) => { note.textContent = text; };
    const setState = (st) => box.setAttribute("data-state", st);
    setState("empty");
    if (!T) { say("3D player unavailable: index.files/three-viewer.min.js did not load"); return { show() {} }; }
    let renderer;
    try {
      renderer = new T.WebGLRenderer({ canvas, antialias: true });
    } catch (e) {
      say("3D player unavailable: this browser has no WebGL"); setState("error"); return { show() {} };
    }
    renderer.outputColorSpace = T.SRGBColorSpace;
    renderer.localClippingEnabled = true;
    const scene = new T.Scene();
    scene.background = new T.Color(0x2a2e33);
    scene.add(new T.HemisphereLight(0xffffff, 0x444444, 2.2));
    const sun = new T.DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, 8, 5);
    scene.add(sun);
    const camera = new T.PerspectiveCamera(45, 4 / 3, 0.05, 500);
    const controls = new T.OrbitControls(camera, canvas);
    const loader = new T.GLTFLoader();
    let last = performance.now();
    const delta = () => { const now = performance.now(), d = (now - last) / 1000; last = now; return Math.min(d, 1); };
    let loaded = [], mixer = null, action = null, fps = 30, frames = 0, playing = false, dirty = true, token = 0;
    controls.addEventListener("change", () => { dirty = true; });
    const onFile = location.protocol === "file:";

    function resize() {
      const w = canvas.clientWidth, h = canvas.clientHeight;
      if (!w || !h) return;
      if (canvas.width !== Math.round(w * devicePixelRatio) || canvas.height !== Math.round(h * devicePixelRatio)) {
        renderer.setPixelRatio(devicePixelRatio);
        renderer.setSize(w, h, false);
        camera.aspect = w / h;
        camera.updateProjectionMatrix();
        dirty = true;
      }
    }
    function clear() {
      for (const o of loaded) {
        scene.remove(o);
        o.traverse((m) => { // free the GPU buffers of the sample shown before
          if (m.geometry) m.geometry.dispose();
          for (const mat of m.material ? [].concat(m.material) : []) {
            for (const v of Object.values(mat)) if (v && v.isTexture) v.dispose();
            mat.dispose();
          }
        });
      }
      loaded = []; mixer = null; action = null; frames = 0; playing = false;
      box.removeAttribute("data-parts"); box.removeAttribute("data-frame");
      $("play").disabled = true; $("scrub").disabled = true; $("frame").textContent = "frame –";
      dirty = true;
    }
    const extrasOf = (gltf) => {
      const j = gltf.parser.json;
      return Object.assign({}, (j.asset || {}).extras, j.extras, ((j.scenes || [])[j.scene || 0] || {}).extras);
    };
    // the room file a body-only motion.glb names (`extras.room = "../../room.glb"`), else null
    const namedRoom = (gltf) => {
      const room = extrasOf(gltf).room;
      return typeof room === "string" && /\.gl(b|tf)$/i.test(room) ? room : null;
    };
    // whether the file holds its room itself (today's self-contained motion.glb, or extras.room "embedded")
    const hasRoom = (gltf) => extrasOf(gltf).room === "embedded" ||
      (gltf.parser.json.nodes || []).some((n) => n.name === "room" && n.mesh !== undefined);
    const isStatic = (m) => m.isMesh && !m.isSkinnedMesh && !m.morphTargetInfluences;
    function frameCamera() {
      // framed on the room: a morph-target body's bounding box adds up every target's displacement
      const all = new T.Box3();
      for (const o of loaded) o.updateMatrixWorld(true);
      for (const o of loaded) o.traverse((m) => { if (isStatic(m)) all.expandByObject(m, false); });
      if (all.isEmpty()) for (const o of loaded) all.expandByObject(o);
      if (all.isEmpty()) return;
      const size = all.getSize(new T.Vector3()), centre = all.getCenter(new T.Vector3());
      // dollhouse view: the room is cut 2.1 m above its floor so the camera sees in over the walls
      const cut = new T.Plane(new T.Vector3(0, -1, 0), all.min.y + Math.min(2.1, size.y - 0.05));
      for (const o of loaded) o.traverse((m) => {
        if (!isStatic(m)) return;
        for (const mat of [].concat(m.material)) { mat.clippingPlanes = [cut]; mat.side = T.DoubleSide; }
      });
      const target = new T.Vector3(centre.x, all.min.y + 0.8, centre.z);
      const r = Math.max(size.x, size.z, 2);
      camera.position.copy(target).add(new T.Vector3(0.4 * r, 1.1 * r, 0.85 * r));
      camera.near = r / 200; camera.far = r * 20; camera.updateProjectionMatrix();
      controls.target.copy(target);
      controls.update();
    }
    function start(gltf, room) {
      loaded.push(gltf.scene);
      scene.add(gltf.scene);
      if (room) { loaded.push(room.scene); scene.add(room.scene); }
      const ex = extrasOf(gltf);
      fps = Number(ex.fps) > 0 ? Number(ex.fps) : 30;
      if (gltf.animations.length) {
        mixer = new T.AnimationMixer(gltf.scene);
        action = mixer.clipAction(gltf.animations[0]);
        action.setLoop(T.LoopRepeat, Infinity);
        action.play();
        mixer.update(0);
        frames = Math.round(gltf.animations[0].duration * fps) + 1;
        $("scrub").max = String(frames - 1);
        $("play").disabled = false; $("scrub").disabled = false;
        playing = true;
      }
      frameCamera();
      delta();
      box.setAttribute("data-parts", String(loaded.length)); // glTF files shown: 2 with a separate room.glb
      setState(playing ? "playing" : "paused");
      $("play").textContent = playing ? "pause" : "play";
      dirty = true;
    }
    const fail = (what, err) => { say(`${what}: ${err && err.message ? err.message : err}`); setState("error"); };
    function loadUrl(url, roomUrl) {
      const my = ++token;
      clear(); setState("loading"); say("loading " + url + " …");
      loader.load(url, (gltf) => {
        if (my !== token) return;
        const named = namedRoom(gltf); // relative to the motion.glb; else the scene's room.glb, if it has none
        const roomRef = named ? new URL(named, new URL(url, location.href)).href : hasRoom(gltf) ? null : roomUrl;
        if (!roomRef) { say(""); start(gltf, null); return; }
        loader.load(roomRef, (room) => { if (my === token) { say(""); start(gltf, room); } }, undefined,
          (err) => { if (my === token) { start(gltf, null); say("room not loaded: " + (err.message || err)); } });
      }, undefined, (err) => { if (my === token) fail("cannot load " + url, err); });
    }
    function loadFiles(files) {
      const my = ++token;
      const list = [...files];
      const rooms = list.filter((f) => /(^|\/)room\.glb$/i.test(f.name));
      const body = list.find((f) => !rooms.includes(f)) || list[0];
      if (!body) return;
      clear(); setState("loading"); say("reading " + body.name + " …");
      const parse = (file) => file.arrayBuffer().then((buf) => loader.parseAsync(buf, ""));
      parse(body).then((gltf) => {
        const roomFile = hasRoom(gltf) ? null : rooms.find((f) => f !== body);
        if (roomFile) return parse(roomFile).then((room) => [gltf, room, ""]);
        return [gltf, null, namedRoom(gltf) ? "choose its room.glb too (both files at once) to see the room" : ""];
      }).then(([gltf, room, message]) => { if (my === token) { say(message); start(gltf, room); } })
        .catch((err) => { if (my === token) fail("cannot read " + body.name, err); });
    }
    $("open-glb").addEventListener("change", (ev) => loadFiles(ev.target.files));
    box.addEventListener("dragover", (ev) => ev.preventDefault());
    box.addEventListener("drop", (ev) => { ev.preventDefault(); loadFiles(ev.dataTransfer.files); });
    $("play").addEventListener("click", () => {
      if (!action) return;
      playing = !playing;
      delta();
      $("play").textContent = playing ? "pause" : "play";
      setState(playing ? "playing" : "paused");
    });
    $("scrub").addEventListener("input", () => {
      if (!action) return;
      playing = false;
      $("play").textContent = "play";
      setState("paused");
      action.time = Number($("scrub").value) / fps;
      mixer.update(0);
      dirty = true;
    });
    function tick() {
      requestAnimationFrame(tick);
      resize();
      const dt = delta();
      if (mixer && playing) { mixer.update(dt); dirty = true; }
      if (action) {
        const f = Math.min(frames - 1, Math.round(action.time * fps));
        $("frame").textContent = `frame ${f} / ${frames - 1} · ${fps} fps`;
        box.setAttribute("data-frame", f);
        if (playing) $("scrub").value = String(f);
      }
      if (dirty) { renderer.render(scene, camera); dirty = false; box.setAttribute("data-rendered", "1"); }
    }
    requestAnimationFrame(tick);
    return {
      show(glb, roomUrl) {
        if (!glb) { ++token; clear(); setState("empty"); say("no motion.glb for this row"); return; }
        if (onFile) {
          ++token; clear(); setState("empty");
          $("open-label").hidden = false;
          say("Browsers do not let a file:// page read motion.glb: run `scenemotion browse OUT --serve`, " +
              "or open this sample's motion.glb (and its room.glb) with the button below.");
          return;
        }
        loadUrl(glb, roomUrl);
      },
      loadFiles,
      get frame() { return action ? Math.min(frames - 1, Math.round(action.time * fps)) : null; },
      get playing() { return playing; },
    };
  }

  // ---- start: table, tree, and the sample named in the URL (or the first one) -----------------------
  renderTree();
  renderTable();
  performance.mark("sm-table");
  window.smReady = performance.now(); // the list is usable
  setTimeout(() => { // the player next, so that the list can paint first
    player = makePlayer();
    performance.mark("sm-player");
    const wanted = decodeURIComponent((location.hash.match(/^#sample=(.*)$/) || [])[1] || "");
    let first = D.rows.findIndex((r) => wanted && r[F.folder] === wanted);
    if (first < 0) first = D.rows.findIndex((r) => r[F.glb]);
    if (first >= 0) select(first, false);
    window.smBrowser = { state, data: D, player, select, render: renderTable };
  }, 0);
});
