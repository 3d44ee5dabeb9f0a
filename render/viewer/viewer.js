// mhvcsp 4D viewer: plays the edited scene (scene.glb, one node per actor and frame) and shows
// each key segment's solution group, its equally good poses and `mhvcsp explain` of the chosen pose
// and the truth. State in the URL: ?frame=N&camera=orbit|A|B&naive=1&key=NAME&pose=I&family=0&why=1&ui=0
// (&scrub=M moves the scrubber to M after the first frame, through its input event)
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { MeshoptDecoder } from 'three/addons/libs/meshopt_decoder.module.js';

const statusEl = document.getElementById('status');
const errors = [];
function fail(message) {
  errors.push(String(message));
  statusEl.dataset.state = 'error';
  statusEl.textContent = 'error: ' + errors.join('; ');
  document.title = 'mhvcsp viewer: error';
  report();
}
// tell the serving process (`mhvcsp view --serve`, the tests) the state; other servers ignore it
function report() {
  const q = new URLSearchParams({ state: statusEl.dataset.state, ms: statusEl.dataset.firstFrameMs || '',
    errors: errors.join('; '), phases: JSON.stringify(phases) });
  fetch('__report?' + q.toString()).catch(() => {});
}
window.addEventListener('error', (e) => fail(e.message || e.error));
window.addEventListener('unhandledrejection', (e) => fail((e.reason && e.reason.message) || e.reason));

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
if (params.get('ui') === '0') document.body.classList.add('noui');

// z up (the toolkit) -> y up (three.js / glTF): (x, y, z) -> (x, z, -y)
const yUp = (p) => new THREE.Vector3(p[0], p[2], -p[1]);
const rowMajor = (a) => new THREE.Matrix4().set(...a);
const pad = (t) => String(t).padStart(4, '0');

const state = { frame: 0, camera: 'orbit', naive: false, key: 0, pose: null, family: true, why: false, playing: false };
let data, root, nodes = {}, rest = new Map(), ghost, ghostMat;
let renderer, scene, orbitCam, fpCam, controls, firstDrawn = false;
const phases = { start: Math.round(performance.now()) };
const mark = (name) => { phases[name] = Math.round(performance.now()); };

const loader = new GLTFLoader();
loader.setMeshoptDecoder(MeshoptDecoder);
const loadGltf = (file) => new Promise((resolve, reject) => loader.load(file, resolve, undefined, reject));

async function main() {
  data = await (await fetch('viewer.json')).json();
  mark('json');
  readURL();
  // the piece holding the requested frame first, drawn at once; then the others from there on
  const chunks = data.glb.chunks;
  const first = Math.max(0, chunks.findIndex((c) => state.frame >= c.start && state.frame < c.stop));
  const loading = loadGltf(chunks[first].file);
  setupScene();  // creating the WebGL context takes long in software: while the piece arrives
  const gltf = await loading;
  mark('glb');
  addChunk(gltf);
  mark('scene');
  setupUI();
  mark('setup');
  apply(true, false);
  mark('apply');
  render();  // at once: the other pieces' decoding must not delay the first frame
  if (params.has('scrub')) {  // move the scrubber as a user would (for the tests)
    $('frame').value = params.get('scrub');
    $('frame').dispatchEvent(new Event('input'));
  }
  for (let i = 1; i < chunks.length; i++) {
    const c = (first + i) % chunks.length;
    addChunk(await loadGltf(chunks[c].file));
    if (state.frame >= chunks[c].start && state.frame < chunks[c].stop) apply(false);
  }
  mark('all');
  for (const a of data.actors) {
    const missing = nodes[a].findIndex((o) => !o);
    if (missing >= 0) throw new Error(`the scene files hold no node ${a}_${pad(missing)}`);
  }
  statusEl.dataset.loaded = 'all';
}

let material;
function addChunk(gltf) {
  const r = gltf.scene.getObjectByName('mhvcsp');
  for (const o of [...r.children]) {
    const m = /^(.+)_(\d{4})$/.exec(o.name);
    if (!m || !nodes[m[1]]) continue;
    o.traverse((x) => { if (x.isMesh) x.material = material; });
    nodes[m[1]][Number(m[2])] = o;
    rest.set(o, [o.position.clone(), o.quaternion.clone()]);
    o.visible = false;
    root.add(o);
  }
}

function setupScene() {
  renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setSize(innerWidth, innerHeight);
  $('view').appendChild(renderer.domElement);
  mark('webgl');
  scene = new THREE.Scene();
  scene.background = new THREE.Color(0xffffff);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x888888, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(-2, 4, 3);
  scene.add(sun);
  root = new THREE.Group();
  root.name = 'mhvcsp';
  root.rotation.x = -Math.PI / 2;  // the toolkit's z up is three.js' y up
  scene.add(root);
  // one lit material for all captures (the files have no normals, which makes three.js shade flat)
  material = new THREE.MeshStandardMaterial({ vertexColors: true, side: THREE.DoubleSide, roughness: 1, metalness: 0 });
  for (const a of data.actors) nodes[a] = new Array(data.frames);
  const [lo, hi] = data.box;
  const c = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
  const size = Math.max(hi[0] - lo[0], hi[1] - lo[1], 2.0);
  const ground = new THREE.GridHelper(Math.ceil(size + 4), Math.ceil(size + 4) * 2, 0x999999, 0xcccccc);
  ground.position.copy(yUp([Math.round(c[0]), Math.round(c[1]), 0]));
  scene.add(ground);
  // the orbit starts south of the actors (as the renders' orbit) and follows them over time
  let spread = 0;
  for (let t = 0; t < data.frames; t += Math.max(1, Math.floor(data.frames / 16))) {
    const e = data.actors.map((a) => eyeAt(a, t, false));
    for (const p of e) spread = Math.max(spread, Math.hypot(p[0] - e[0][0], p[1] - e[0][1]));
  }
  const radius = 0.5 * spread + 1.0;
  orbitCam = new THREE.PerspectiveCamera(45, innerWidth / innerHeight, 0.05, 200);
  const dist = radius / Math.sin(THREE.MathUtils.degToRad(22.5));
  const e = THREE.MathUtils.degToRad(20);
  const target = actorsCenter(state.frame, false);
  orbitCam.position.copy(yUp([target[0], target[1] - dist * Math.cos(e), target[2] + dist * Math.sin(e)]));
  controls = new OrbitControls(orbitCam, renderer.domElement);
  controls.target.copy(yUp(target));
  controls.update();
  controls.addEventListener('change', draw);
  fpCam = new THREE.PerspectiveCamera(70, innerWidth / innerHeight, 0.2, 200);
  ghostMat = new THREE.MeshStandardMaterial({ color: 0x22aa44, transparent: true, opacity: 0.35, depthWrite: false,
    side: THREE.DoubleSide, roughness: 1, metalness: 0 });
  ghost = new THREE.Group();
  ghost.matrixAutoUpdate = false;
  root.add(ghost);
  addEventListener('resize', () => {
    renderer.setSize(innerWidth, innerHeight);
    for (const cam of [orbitCam, fpCam]) { cam.aspect = innerWidth / innerHeight; cam.updateProjectionMatrix(); }
    draw();
  });
}

// normals are computed when a mesh is first shown (positions are quantised with one step on
// every axis, so the directions are those of the mesh in metres)
function withNormals(o) {
  o.traverse((m) => {
    if (m.isMesh && !m.geometry.attributes.normal) m.geometry.computeVertexNormals();
  });
}

function eyeAt(a, t, naive) {
  const m = naive ? new THREE.Matrix4() : rowMajor(data.transform[a][t]);
  return new THREE.Vector3(...data.eye[a][t]).applyMatrix4(m).toArray();
}

// (3,) z up: mean of the actors' eyes at frame t, at 0.55 of their height (as render.run)
function actorsCenter(t, naive) {
  const e = data.actors.map((a) => eyeAt(a, t, naive));
  const c = [0, 1, 2].map((i) => e.reduce((s, p) => s + p[i], 0) / e.length);
  return [c[0], c[1], 0.55 * c[2]];
}

function follow() {
  const c = yUp(actorsCenter(state.frame, state.naive));
  const d = c.clone().sub(controls.target);
  orbitCam.position.add(d);
  controls.target.copy(c);
  controls.update();
}

function keyAt(t) { return data.keys.findIndex((k) => t >= k.start && t < k.stop); }

function setupUI() {
  const cam = $('camera');
  for (const a of data.actors) cam.add(new Option(`first person ${a}`, a));
  cam.onchange = () => { state.camera = cam.value; apply(); };
  $('naive').onchange = () => { state.naive = $('naive').checked; apply(); };
  const slider = $('frame');
  slider.max = data.frames - 1;
  slider.oninput = () => { state.frame = Number(slider.value); apply(); };
  $('play').onclick = togglePlay;
  addEventListener('keydown', (e) => {
    if (e.key === ' ') { togglePlay(); e.preventDefault(); }
    if (e.key === 'ArrowRight') { state.frame = Math.min(data.frames - 1, state.frame + 1); apply(); }
    if (e.key === 'ArrowLeft') { state.frame = Math.max(0, state.frame - 1); apply(); }
  });
  const bar = $('keys');
  data.keys.forEach((k, i) => {
    const el = document.createElement('div');
    el.className = 'key';
    el.style.left = `${100 * k.start / data.frames}%`;
    el.style.width = `${100 * (k.stop - k.start) / data.frames}%`;
    el.textContent = el.title = k.name;
    el.onclick = () => { state.frame = k.stop - 1; state.key = i; apply(); };
    bar.appendChild(el);
    $('key').add(new Option(k.name, String(i)));
  });
  const cursor = document.createElement('div');
  cursor.className = 'cursor';
  cursor.id = 'cursor';
  bar.appendChild(cursor);
  $('key').onchange = () => { state.key = Number($('key').value); state.pose = null; apply(); };
  $('family').onchange = () => { state.family = $('family').checked; apply(); };
  $('why').ontoggle = () => { if (state.why !== $('why').open) { state.why = $('why').open; writeURL(); } };
  if (!data.keys.length) { $('cloud').style.display = 'none'; $('why').style.display = 'none'; }
  setupCloud();
}

function readURL() {
  const f = Number.parseInt(params.get('frame') ?? '0', 10);
  state.frame = Number.isFinite(f) ? Math.max(0, Math.min(data.frames - 1, f)) : 0;
  const c = params.get('camera') || 'orbit';
  state.camera = c === 'orbit' || data.actors.includes(c) ? c : 'orbit';
  state.naive = params.get('naive') === '1';
  const k = data.keys.findIndex((x) => x.name === params.get('key'));
  const here = keyAt(state.frame);
  state.key = k >= 0 ? k : here >= 0 ? here : 0;
  state.family = params.get('family') !== '0';
  state.why = params.get('why') === '1';
  const p = params.get('pose');
  const kk = data.keys[state.key];
  const sk = kk && kk.solutions;
  if (p !== null && sk && sk.index.length) {
    const r = Number(p);
    if (poseAt(kk, r)) state.pose = r;  // a row drawn (of the group or its equally good poses)
    else {
      const i = Math.max(0, Math.min(sk.index.length - 1, Math.round(r / sk.step)));
      state.pose = Number.isFinite(i) ? sk.index[i] : null;
    }
  } else state.pose = null;
}

function writeURL() {
  const q = new URLSearchParams(location.search);
  q.set('frame', state.frame);
  q.set('camera', state.camera);
  if (state.naive) q.set('naive', '1'); else q.delete('naive');
  if (data.keys[state.key]) q.set('key', data.keys[state.key].name);
  if (state.pose !== null) q.set('pose', state.pose); else q.delete('pose');
  if (!state.family) q.set('family', '0'); else q.delete('family');
  if (state.why) q.set('why', '1'); else q.delete('why');
  history.replaceState(null, '', '?' + q.toString());
}

function togglePlay() {
  state.playing = !state.playing;
  $('play').textContent = state.playing ? 'pause' : 'play';
  if (state.playing) {
    let last = performance.now();
    const step = (now) => {
      if (!state.playing) { writeURL(); return; }
      if (now - last >= 1000 / data.fps) {
        last = now;
        state.frame = (state.frame + 1) % data.frames;
        apply(false);
      }
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  } else writeURL();
}

// the key's second actor (B of a two-actor run) placed at pose p instead of the chosen one, in
// the edited scene, at frame t of key k: M_1(t) Q M_1(t)^-1 M_2(t),
// Q = T(p.xy) Rz(p.phi - c.phi) T(-c.xy) in the first actor's capture coordinates.
function keyPair(k) {
  return k.between || [data.anchor, data.actors.find((a) => a !== data.anchor) || data.actors[1]];
}

function ghostMatrix(k, p, t) {
  const c = k.chosen;
  const d = THREE.MathUtils.degToRad(p.phi - c.phi);
  const q = new THREE.Matrix4().makeTranslation(p.x, p.y, 0)
    .multiply(new THREE.Matrix4().makeRotationZ(d))
    .multiply(new THREE.Matrix4().makeTranslation(-c.x, -c.y, 0));
  const [first, other] = keyPair(k);
  const ma = rowMajor(data.transform[first][t]);
  const mb = rowMajor(data.transform[other][t]);
  return { m: ma.clone().multiply(q).multiply(ma.clone().invert()).multiply(mb), actor: other };
}

// the pose of CSV row r of key k among the points in viewer.json (rounded for drawing), or null
function poseAt(k, r) {
  for (const [s, family] of [[k.family, true], [k.solutions, false]]) {
    const i = s ? s.index.indexOf(r) : -1;
    if (i >= 0) return { x: s.x[i], y: s.y[i], phi: s.phi[i], row: r, family: family || (k.family ? k.family.index.includes(r) : false) };
  }
  return null;
}

function pickedPose() {
  const k = data.keys[state.key];
  if (!k || state.pose === null || !k.solutions || !k.chosen) return null;
  return poseAt(k, state.pose);
}

// the exact grid coordinate nearest v (viewer.json rounds the points; the command needs the pose itself)
function exact(values, v) {
  if (!values || !values.length) return v;
  let best = values[0];
  for (const x of values) if (Math.abs(x - v) < Math.abs(best - v)) best = x;
  return best;
}

// `mhvcsp explain` of the chosen pose and the truth (computed when the viewer was written), and the
// command for a picked pose; a picked pose is a row of the solution group, so every constraint holds
function showExplain() {
  const k = data.keys[state.key];
  const why = $('why');
  if (!k) return;
  const sig = `${state.key} ${state.pose}`;
  if (why.dataset.sig === sig) return;
  why.dataset.sig = sig;
  const ex = k.explain || { poses: [] };
  const verdict = (e) => !e ? 'not computed' : e.holds ? 'a solution' : `not a solution (${e.failing.join(', ')} ${e.failing.length === 1 ? 'fails' : 'fail'})`;
  $('whysummary').textContent = `explain ${k.name}: ` +
    (ex.poses.length ? ex.poses.map((p) => `${p.what} ${verdict(p.explanation)}`).join(' · ') : 'no pose to explain');
  const body = $('whybody');
  body.replaceChildren();
  for (const p of ex.poses) {
    const div = document.createElement('div');
    div.className = 'pose';
    div.dataset.what = p.what;
    div.dataset.holds = p.explanation ? String(p.explanation.holds) : '';
    const pre = document.createElement('pre');
    pre.textContent = p.text || `${p.what}: not computed when the viewer was written (no cache, or mhvcsp view --no-explain); the command prints it`;
    const code = document.createElement('code');
    code.textContent = p.command;
    div.append(pre, code);
    body.appendChild(div);
  }
  const picked = pickedPose();
  const info = $('pickinfo'), cmd = $('pickcmd');
  info.classList.toggle('none', !picked);
  if (!picked) {
    info.textContent = 'click a pose: ghost of B, explain command; drag: turn';
    info.title = '';
    cmd.textContent = '';
    return;
  }
  const g = k.grid || {};
  const x = exact(g.x, picked.x), y = exact(g.y, picked.y), phi = exact(g.phi, picked.phi);
  const c = k.chosen;
  const mm = Math.round(1000 * Math.hypot(x - c.x, y - c.y));
  const deg = Math.abs(((phi - c.phi + 540) % 360) - 180);
  info.textContent = `row ${picked.row}: a solution${picked.family ? ', equally good' : ''}; ` +
    `${mm} mm, ${deg.toFixed(1)} deg from the chosen pose`;
  info.title = 'a row of the solution group: every constraint holds there' +
    (picked.family ? ', and an equally good chain passes through it' : '');
  cmd.textContent = ex.command ? ex.command.replace('X,Y,PHI', `${x},${y},${phi}`) : '';
}

function apply(url = true, redraw = true) {
  const t = state.frame;
  for (const a of data.actors) {
    nodes[a].forEach((o, i) => { if (o) o.visible = i === t; });
    if (nodes[a][t]) withNormals(nodes[a][t]);
    for (const o of nodes[a]) {
      if (!o) continue;
      const [p, q] = rest.get(o);
      if (state.naive) { o.position.set(0, 0, 0); o.quaternion.identity(); } else { o.position.copy(p); o.quaternion.copy(q); }
    }
  }
  follow();
  ghost.clear();
  const k = data.keys[state.key];
  const p = pickedPose();
  if (p && !state.naive && t >= k.start && t < k.stop && nodes[keyPair(k)[1]][t]) {
    const g = ghostMatrix(k, p, t);
    ghost.matrix.copy(g.m);
    const inner = nodes[g.actor][t].children[0].clone();
    inner.traverse((o) => { if (o.isMesh) o.material = ghostMat; });
    ghost.add(inner);
  }
  $('frame').value = t;
  $('camera').value = state.camera;
  $('naive').checked = state.naive;
  $('key').value = String(state.key);
  $('family').checked = state.family;
  $('why').open = state.why;
  $('cursor').style.left = `${100 * (t + 0.5) / data.frames}%`;
  const here = keyAt(t);
  $('info').textContent = `frame ${t} / ${data.frames - 1} · ` +
    data.actors.map((a) => `${a} source ${data.source[a][t]}`).join(' · ') +
    (here >= 0 ? ` · key ${data.keys[here].name}` : ' · transitional');
  if (url) writeURL();
  drawCloud();
  showExplain();
  if (redraw) draw();
}

function currentCamera() {
  if (state.camera === 'orbit') { controls.enabled = true; return orbitCam; }
  controls.enabled = false;
  const a = state.camera, t = state.frame;
  const m = state.naive ? new THREE.Matrix4() : rowMajor(data.transform[a][t]);
  const eye = new THREE.Vector3(...data.eye[a][t]).applyMatrix4(m);
  const gaze = new THREE.Vector3(...data.gaze[a][t]).transformDirection(m);
  fpCam.position.copy(yUp(eye.toArray()));
  fpCam.up.set(0, 1, 0);
  fpCam.lookAt(yUp(eye.clone().add(gaze).toArray()));
  return fpCam;
}

let pending = false;
function draw() {
  if (pending) return;
  pending = true;
  requestAnimationFrame(() => {
    pending = false;
    render();
  });
}

function render() {
  renderer.render(scene, currentCamera());
  if (firstDrawn) return;
  firstDrawn = true;
  renderer.getContext().finish();
  mark('drawn');
  const ms = Math.round(performance.now());
  statusEl.dataset.firstFrameMs = ms;
  if (!errors.length) {
    statusEl.dataset.state = 'ready';
    statusEl.textContent = `ready: ${data.frames} frames, first frame in ${ms} ms`;
    document.title = `mhvcsp viewer: ready frame=${state.frame}`;
  }
  report();
}

// -- the solution group as a point cloud (x, y, phi), an oblique view turned by dragging --------
const cloud = { az: -0.6, el: 0.5, pts: [], drag: null };
const FAMILY = '#000';
function setupCloud() {
  const cv = $('cloudcanvas');
  cv.addEventListener('pointerdown', (e) => { cloud.drag = { x: e.offsetX, y: e.offsetY, az: cloud.az, moved: false }; });
  cv.addEventListener('pointermove', (e) => {
    if (!cloud.drag) return;
    const dx = e.offsetX - cloud.drag.x;
    if (Math.abs(dx) > 3) cloud.drag.moved = true;
    if (cloud.drag.moved) { cloud.az = cloud.drag.az + dx * 0.01; drawCloud(); }
  });
  cv.addEventListener('pointerup', (e) => {
    const d = cloud.drag; cloud.drag = null;
    if (!d || d.moved) return;
    let best = -1, bd = 64;
    cloud.pts.forEach(([px, py, idx]) => {
      const r = (px - e.offsetX) ** 2 + (py - e.offsetY) ** 2;
      if (r < bd) { bd = r; best = idx; }
    });
    if (best >= 0) {
      state.pose = best;
      const k = data.keys[state.key];
      if (state.frame < k.start || state.frame >= k.stop) state.frame = k.stop - 1;
      apply();
    }
  });
}

let cloudDrawn = '';
function drawCloud() {
  const sig = `${state.key} ${state.pose} ${state.family} ${cloud.az}`;
  if (sig === cloudDrawn) return;
  cloudDrawn = sig;
  const cv = $('cloudcanvas'), g = cv.getContext('2d');
  g.clearRect(0, 0, cv.width, cv.height);
  cloud.pts = [];
  const k = data.keys[state.key];
  if (!k || !k.solutions || !k.solutions.count) {
    $('cloudinfo').textContent = k ? 'no solution file' : '';
    return;
  }
  const s = k.solutions;
  const extra = [k.chosen, k.truth].filter(Boolean);
  const range = (v) => v.reduce(([lo, hi], x) => [Math.min(lo, x), Math.max(hi, x)], [Infinity, -Infinity]);
  const [xlo, xhi] = range(s.x.concat(extra.map((p) => p.x))), [ylo, yhi] = range(s.y.concat(extra.map((p) => p.y)));
  const cx = (xlo + xhi) / 2, cy = (ylo + yhi) / 2;
  const half = Math.max(xhi - xlo, yhi - ylo, 0.02) / 2;
  const ca = Math.cos(cloud.az), sa = Math.sin(cloud.az), ce = Math.cos(cloud.el), se = Math.sin(cloud.el);
  const W = cv.width, H = cv.height, S = 0.32 * Math.min(W, H);
  const ref = k.chosen ? k.chosen.phi : s.phi[0];
  const rel = (phi) => ((phi - ref + 540) % 360) - 180;  // degrees from the chosen facing
  const ds = s.phi.map(rel).concat(extra.map((p) => rel(p.phi)));
  const [dlo, dhi] = range(ds), dmid = (dlo + dhi) / 2, dhalf = Math.max((dhi - dlo) / 2, 2);
  const proj = (x, y, phi) => {
    const u = (x - cx) / half, v = (y - cy) / half, w = (rel(phi) - dmid) / dhalf;
    const X = ca * u - sa * v, D = sa * u + ca * v;
    return [W / 2 + S * X, H / 2 - S * (w * ce + D * se)];
  };
  const floor = ref + dmid - dhalf;
  g.strokeStyle = '#bbb';
  g.beginPath();
  for (const [a, b] of [[[-1, -1], [1, -1]], [[1, -1], [1, 1]], [[1, 1], [-1, 1]], [[-1, 1], [-1, -1]]]) {
    const p = proj(cx + a[0] * half, cy + a[1] * half, floor), q = proj(cx + b[0] * half, cy + b[1] * half, floor);
    g.moveTo(...p); g.lineTo(...q);
  }
  const phiAt = (d) => ref + d;
  const o = proj(cx - half, cy - half, phiAt(dmid - dhalf)), top = proj(cx - half, cy - half, phiAt(dmid + dhalf));
  g.moveTo(...o); g.lineTo(...top);
  g.stroke();
  g.fillStyle = '#666';
  const deg = (d) => Math.round((((ref + d) % 360) + 360) % 360);
  g.fillText(dhalf >= 170 ? 'phi: all turns (up)' : `phi ${deg(dmid - dhalf)}..${deg(dmid + dhalf)} deg (up)`, 4, 10);
  g.fillText(`x, y: ${(2 * half).toFixed(2)} m`, 4, H - 4);
  // points in 10-degree colour bins: one fill style per bin, not per point
  const bins = Array.from({ length: 36 }, () => []);
  for (let i = 0; i < s.x.length; i++) {
    const [px, py] = proj(s.x[i], s.y[i], s.phi[i]);
    bins[Math.floor((((s.phi[i] % 360) + 360) % 360) / 10)].push(px, py);
    cloud.pts.push([px, py, s.index[i]]);
  }
  bins.forEach((b, j) => {
    g.fillStyle = `hsl(${10 * j + 5}, 70%, 45%)`;
    for (let i = 0; i < b.length; i += 2) g.fillRect(b[i] - 1, b[i + 1] - 1, 2, 2);
  });
  // the poses on equally good chains (result.json choice.family), black and a little larger
  const f = state.family && k.family ? k.family : null;
  if (f) {
    g.fillStyle = FAMILY;
    for (let i = 0; i < f.x.length; i++) {
      const [px, py] = proj(f.x[i], f.y[i], f.phi[i]);
      g.fillRect(px - 1.5, py - 1.5, 3, 3);
      cloud.pts.push([px, py, f.index[i]]);
    }
  }
  const drawn = { group: s.x.length, family: f ? f.x.length : 0, chosen: k.chosen ? 1 : 0, truth: k.truth ? 1 : 0 };
  window.mhvcspDrawn = { ...(window.mhvcspDrawn || {}), [k.name]: drawn };
  $('cloud').dataset.drawn = JSON.stringify({ key: k.name, ...drawn });
  // markers with a white halo, so they read on any hue
  const stroke = (path, color) => {
    g.lineWidth = 4; g.strokeStyle = '#fff'; g.beginPath(); path(); g.stroke();
    g.lineWidth = 2; g.strokeStyle = color; g.beginPath(); path(); g.stroke();
    g.lineWidth = 1;
  };
  const ring = (p, color, r) => {
    if (!p) return;
    const [px, py] = proj(p.x, p.y, p.phi);
    stroke(() => g.arc(px, py, r, 0, 2 * Math.PI), color);
  };
  ring(k.chosen, '#000', 5);
  ring(pickedPose(), '#0a0', 6);
  if (k.truth) {
    const [px, py] = proj(k.truth.x, k.truth.y, k.truth.phi);
    stroke(() => { g.moveTo(px - 6, py); g.lineTo(px + 6, py); g.moveTo(px, py - 6); g.lineTo(px, py + 6); }, '#000');
  }
  const shown = s.x.length < s.count ? ` (${s.x.length} shown)` : '';
  const fam = k.family ? ` · ${k.family.count} equally good` : '';
  $('cloudinfo').textContent = `${s.count} solutions${shown}${fam}`;
}

main().catch((e) => fail(e && e.message ? e.message : e));
