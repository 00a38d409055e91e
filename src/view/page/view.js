// lpnnd's live view: the level (its glTF) and its probes in 3D, following the daemon's events.
// The server is src/view/mod.rs; the SH convention is the README's ("The probe file").
import {
  WebGLRenderer, Scene, PerspectiveCamera, Color, Vector3, Box3, Plane, HemisphereLight, DirectionalLight,
  SphereGeometry, IcosahedronGeometry, InstancedBufferGeometry, InstancedBufferAttribute,
  InstancedInterleavedBuffer, InterleavedBufferAttribute, BufferGeometry, Float32BufferAttribute,
  ShaderMaterial, LineBasicMaterial, MeshBasicMaterial, Mesh, LineSegments, InstancedMesh, Object3D,
  FrontSide, ACESFilmicToneMapping, GLTFLoader, OrbitControls,
} from './three.min.js';

// What the page shows, for people (the sidebar) and for the browser tests (read over CDP).
const view = { ready: false, instances: 0, inside: 0, evalPoints: 0, levelMeshes: 0, sceneHash: null, errors: [], lastChange: null };
window.lpnnView = view;
const report = (message) => {
  view.errors.push(String(message));
  document.getElementById('status').textContent = `Error: ${message}`;
};
window.addEventListener('error', (e) => report(e.message));
window.addEventListener('unhandledrejection', (e) => report(e.reason?.message ?? e.reason));

const $ = (id) => document.getElementById(id);
const viewport = $('viewport');
const renderer = new WebGLRenderer({ antialias: true });
renderer.toneMapping = ACESFilmicToneMapping;
renderer.localClippingEnabled = true;
viewport.appendChild(renderer.domElement);
const scene = new Scene();
scene.background = new Color(0x20242a);
const camera = new PerspectiveCamera(50, 1, 0.01, 1000);
const controls = new OrbitControls(camera, renderer.domElement);
view.cameraPosition = () => camera.position.toArray();
// The level is lit for reading its shapes, not as the engine would light it (its own lights'
// units would need the engine's exposure); the probes carry the light lpnnd computed.
scene.add(new HemisphereLight(0xffffff, 0x445566, 1.6));
const headlight = new DirectionalLight(0xffffff, 1.2);
scene.add(headlight, headlight.target);
const cutPlane = new Plane(new Vector3(0, -1, 0), 1e9);

let renderQueued = false;
function render() {
  if (renderQueued) return;
  renderQueued = true;
  requestAnimationFrame(() => {
    renderQueued = false;
    headlight.position.copy(camera.position);
    headlight.target.position.copy(controls.target);
    renderer.render(scene, camera);
  });
}
controls.addEventListener('change', render);
new ResizeObserver(() => {
  const { clientWidth: w, clientHeight: h } = viewport;
  renderer.setSize(w, h);
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
  render();
}).observe(viewport);

// ---- Probes: instanced spheres shaded by their own SH ----

// Irradiance toward n from L2 SH of incident radiance (real orthonormal basis in the order
// 1, y, z, x, xy, yz, 3z²−1, xz, x²−y², no Condon–Shortley phase), with the Ramamoorthi–Hanrahan
// band factors π, 2π/3, π/4; divided by π it is the radiance a white diffuse surface sends back.
const probeVertex = `
uniform float radius;
attribute vec3 offset;
attribute vec3 sh0; attribute vec3 sh1; attribute vec3 sh2; attribute vec3 sh3; attribute vec3 sh4;
attribute vec3 sh5; attribute vec3 sh6; attribute vec3 sh7; attribute vec3 sh8;
attribute float score;
varying vec3 vNormal;
varying vec3 vSh[9];
varying float vScore;
void main() {
  vNormal = normal;
  vSh[0] = sh0; vSh[1] = sh1; vSh[2] = sh2; vSh[3] = sh3; vSh[4] = sh4;
  vSh[5] = sh5; vSh[6] = sh6; vSh[7] = sh7; vSh[8] = sh8;
  vScore = score;
  gl_Position = projectionMatrix * viewMatrix * vec4(offset + position * radius, 1.0);
}`;
const probeFragment = `
uniform float exposure;
uniform int byScore;
varying vec3 vNormal;
varying vec3 vSh[9];
varying float vScore;
const float PI = 3.14159265358979;
vec3 irradiance(vec3 n) {
  vec3 band0 = 0.282094792 * vSh[0];
  vec3 band1 = 0.488602512 * (vSh[1] * n.y + vSh[2] * n.z + vSh[3] * n.x);
  vec3 band2 = 1.092548431 * (vSh[4] * n.x * n.y + vSh[5] * n.y * n.z + vSh[7] * n.x * n.z)
             + 0.315391565 * vSh[6] * (3.0 * n.z * n.z - 1.0)
             + 0.546274215 * vSh[8] * (n.x * n.x - n.y * n.y);
  return PI * band0 + (2.0 * PI / 3.0) * band1 + (PI / 4.0) * band2;
}
// Low scores dark blue, high ones yellow (a viridis-like ramp).
vec3 ramp(float t) {
  return clamp(vec3(0.27 + t * (-0.4 + t * 1.1), 0.0 + t * 0.9, 0.33 + t * (1.0 - t * 1.2)), 0.0, 1.0);
}
void main() {
  vec3 n = normalize(vNormal);
  vec3 colour;
  if (byScore == 1) {
    colour = vScore < 0.0 ? vec3(0.5) : ramp(vScore);
    colour *= 0.55 + 0.45 * max(dot(n, normalize(vec3(0.3, 1.0, 0.5))), 0.0);
  } else {
    colour = max(irradiance(n), vec3(0.0)) / PI * exposure;
  }
  gl_FragColor = vec4(colour, 1.0);
  #include <tonemapping_fragment>
  #include <colorspace_fragment>
}`;

// Written as GLSL 1 (attribute, varying, gl_FragColor), which three.js turns into GLSL 3 and
// which its tone-mapping and colour-space chunks expect.
const probeMaterial = new ShaderMaterial({
  vertexShader: probeVertex,
  fragmentShader: probeFragment,
  uniforms: { radius: { value: 0.1 }, exposure: { value: 1 }, byScore: { value: 0 } },
});
const sphere = new SphereGeometry(1, 20, 14);

function probeMesh(probes) {
  const n = probes.length;
  const geometry = new InstancedBufferGeometry();
  geometry.index = sphere.index;
  geometry.setAttribute('position', sphere.getAttribute('position'));
  geometry.setAttribute('normal', sphere.getAttribute('normal'));
  const offsets = new Float32Array(3 * n);
  const sh = new Float32Array(27 * n);
  const scores = new Float32Array(n);
  probes.forEach((p, i) => {
    offsets.set(p.position, 3 * i);
    sh.set(p.sh, 27 * i);
    scores[i] = p.score ?? -1;
  });
  geometry.setAttribute('offset', new InstancedBufferAttribute(offsets, 3));
  const interleaved = new InstancedInterleavedBuffer(sh, 27);
  for (let k = 0; k < 9; k++) geometry.setAttribute(`sh${k}`, new InterleavedBufferAttribute(interleaved, 3, 3 * k));
  geometry.setAttribute('score', new InstancedBufferAttribute(scores, 1));
  geometry.instanceCount = n;
  const mesh = new Mesh(geometry, probeMaterial);
  mesh.frustumCulled = false;
  return mesh;
}

function tetraEdges(file) {
  const cells = file.tetrahedra?.cells ?? [];
  const seen = new Set();
  const points = [];
  for (const cell of cells) {
    for (let a = 0; a < 4; a++) {
      for (let b = a + 1; b < 4; b++) {
        const [i, j] = cell[a] < cell[b] ? [cell[a], cell[b]] : [cell[b], cell[a]];
        const key = i * 1e7 + j;
        if (seen.has(key)) continue;
        seen.add(key);
        points.push(...file.probes[i].position, ...file.probes[j].position);
      }
    }
  }
  const geometry = new BufferGeometry();
  geometry.setAttribute('position', new Float32BufferAttribute(points, 3));
  return new LineSegments(geometry, new LineBasicMaterial({ color: 0x9ab, transparent: true, opacity: 0.45 }));
}

// ---- What changed since the last probe set of this scene ----

const key = (p) => p.position.join(',');
function lightChange(a, b) {
  let diff = 0, size = 0;
  for (let k = 0; k < 27; k++) {
    diff += (a.sh[k] - b.sh[k]) ** 2;
    size = Math.max(size, a.sh[k] ** 2, b.sh[k] ** 2);
  }
  return size > 0 ? Math.sqrt(diff / 27 / size) : 0;
}
function compare(before, after, threshold) {
  const old = new Map(before.map((p) => [key(p), p]));
  const added = [], moved = [];
  for (const p of after) {
    const q = old.get(key(p));
    if (!q) added.push(p);
    else {
      old.delete(key(p));
      if (lightChange(q, p) > threshold) moved.push(p);
    }
  }
  return { added, removed: [...old.values()], moved };
}
function compareWithPrevious() {
  const threshold = Number($('change-threshold').value);
  open.change = open.previous ? compare(open.previous.probes, open.file.probes, threshold) : null;
  view.lastChange = open.change && { added: open.change.added.length, removed: open.change.removed.length, moved: open.change.moved.length };
}
function changeMarkers(change, radius) {
  const marked = [[change.added, 0x33cc55], [change.removed, 0xff4444], [change.moved, 0xffcc00]];
  const count = marked.reduce((n, [probes]) => n + probes.length, 0);
  const mesh = new InstancedMesh(new IcosahedronGeometry(1, 1), new MeshBasicMaterial({ wireframe: true }), Math.max(count, 1));
  mesh.count = count;
  const place = new Object3D();
  let i = 0;
  for (const [probes, colour] of marked) {
    for (const p of probes) {
      place.position.fromArray(p.position);
      place.scale.setScalar(radius * 1.8);
      place.updateMatrix();
      mesh.setMatrixAt(i, place.matrix);
      mesh.setColorAt(i, new Color(colour));
      i++;
    }
  }
  mesh.frustumCulled = false;
  return mesh;
}

// ---- The open scene ----

const open = { name: null, path: null, level: null, file: null, previous: null, probes: null, edges: null, markers: null, inside: null, change: null, framed: false, exposed: false };
const encodePath = (name) => name.split('/').map(encodeURIComponent).join('/');
let version = 0;

async function loadLevel(name) {
  const gltf = await new GLTFLoader().loadAsync(`/files/${encodePath(name)}?v=${version}`);
  const lights = [];
  let meshes = 0;
  gltf.scene.traverse((o) => {
    if (o.isLight) lights.push(o);
    if (o.isMesh) {
      meshes++;
      for (const m of [o.material].flat()) {
        m.side = FrontSide; // back faces let the eye into rooms, as `report picture` does
        m.clippingPlanes = [cutPlane];
      }
    }
  });
  lights.forEach((l) => l.removeFromParent());
  view.levelMeshes = meshes;
  if (open.level) scene.remove(open.level);
  open.level = gltf.scene;
  scene.add(gltf.scene);
}

async function loadProbes(name) {
  const response = await fetch(`/probes/${encodePath(name)}?v=${version}`);
  if (!response.ok) {
    return null;
  }
  return response.json();
}

function spacing(file) {
  const metres = file.settings?.grid?.spacing ?? 1;
  return metres / (file.units?.metres_per_unit ?? 1);
}

function showProbes(file) {
  for (const part of ['probes', 'edges', 'markers', 'inside', 'eval']) {
    if (open[part]) scene.remove(open[part]);
    open[part] = null;
  }
  view.inside = 0;
  view.evalPoints = 0;
  if (!file) {
    view.instances = 0;
    return;
  }
  const before = open.file;
  open.file = file;
  open.probes = probeMesh(file.probes);
  scene.add(open.probes);
  view.instances = open.probes.geometry.instanceCount;
  view.sceneHash = file.scene?.blake3 ?? null; // which save of the level these probes were placed for
  open.edges = tetraEdges(file);
  open.edges.visible = $('show-tetra').checked;
  scene.add(open.edges);
  open.previous = before;
  compareWithPrevious();
  updateSizes();
  if (!open.exposed) autoExposure(file);
  if ($('show-inside').checked) showInside().catch(report);
  if ($('show-eval').checked) showEval().catch(report);
}

// A layer of points the server gives for the open probe set, fetched when its toggle is first
// turned on: `draw(data, file)` makes its mesh, `failed(response)` says why there is none.
async function showLayer(part, toggle, route, draw, failed) {
  const on = $(toggle).checked;
  if (open[part]) open[part].visible = on;
  if (on && !open[part] && open.file) {
    const file = open.file;
    const response = await fetch(`${route}/${encodePath(open.name)}?v=${version}`);
    if (!response.ok) throw new Error(await failed(response));
    const data = await response.json();
    if (file !== open.file) return; // a newer probe set came meanwhile
    open[part] = draw(data, file);
    scene.add(open[part]);
  }
  render();
}

// Small icosahedra at `positions`, `size` grid spacings across, coloured `paint(i, colour)`.
function pointMarkers(positions, size, file, paint) {
  const mesh = new InstancedMesh(new IcosahedronGeometry(1, 0), new MeshBasicMaterial(), Math.max(positions.length, 1));
  mesh.count = positions.length;
  const place = new Object3D();
  const colour = new Color();
  positions.forEach((p, i) => {
    place.position.fromArray(p);
    place.scale.setScalar(size * spacing(file));
    place.updateMatrix();
    mesh.setMatrixAt(i, place.matrix);
    mesh.setColorAt(i, paint(i, colour));
  });
  mesh.frustumCulled = false;
  return mesh;
}

// The evaluation points `lpnnd eval` wrote beside the probe file, coloured by their luminance
// SMAPE: green at none, through yellow to red at twice the mean or more.
function showEval() {
  return showLayer('eval', 'show-eval', '/eval', ({ positions, lum_smape: errors }, file) => {
    const mean = errors.reduce((a, b) => a + b, 0) / Math.max(errors.length, 1);
    const redness = (i) => (mean > 0 ? Math.min(errors[i] / (2 * mean), 1) : 0);
    view.evalPoints = positions.length;
    return pointMarkers(positions, 0.04, file, (i, colour) => colour.setHSL((1 - redness(i)) / 3, 0.9, 0.5));
  }, async () => 'no evaluation points: run lpnnd eval on this probe file');
}

// The ELPs rejected as inside geometry: the probe file has only their count, so the server finds
// them (with the file's settings) when asked, once per probe set.
function showInside() {
  return showLayer('inside', 'show-inside', '/api/inside', ({ positions }, file) => {
    view.inside = positions.length;
    return pointMarkers(positions, 0.05, file, (_, colour) => colour.setHex(0xd04040));
  }, async (response) => `ELPs inside geometry: ${(await response.text()).trim()}`);
}

function updateSizes() {
  if (!open.file) return;
  const radius = Number($('size').value) * spacing(open.file);
  probeMaterial.uniforms.radius.value = radius;
  if (open.markers) scene.remove(open.markers);
  open.markers = open.change ? changeMarkers(open.change, radius) : null;
  if (open.markers) {
    open.markers.visible = $('show-changes').checked;
    scene.add(open.markers);
  }
  showChange();
  render();
}

function showChange() {
  const c = view.lastChange;
  $('changes').innerHTML = c
    ? `Since the last placement: <span class="added">${c.added} added</span>, <span class="removed">${c.removed} removed</span>, <span class="moved">${c.moved} whose light moved</span>`
    : '';
}

// Exposure that puts the median probe's mean radiance near mid-grey.
function autoExposure(file) {
  const lum = file.probes.map((p) => 0.282095 * (0.2126 * p.sh[0] + 0.7152 * p.sh[1] + 0.0722 * p.sh[2])).filter((l) => l > 0).sort((a, b) => a - b);
  if (!lum.length) return;
  const ev = Math.round(4 * Math.log2(0.4 / lum[Math.floor(lum.length / 2)])) / 4;
  $('exposure').value = Math.max(-8, Math.min(8, ev));
  open.exposed = true;
  updateExposure();
}
function updateExposure() {
  const ev = Number($('exposure').value);
  probeMaterial.uniforms.exposure.value = 2 ** ev;
  $('exposure-value').textContent = `${ev >= 0 ? '+' : ''}${ev} EV`;
  render();
}

function frame() {
  const box = new Box3().setFromObject(open.level);
  if (box.isEmpty()) return;
  const centre = box.getCenter(new Vector3());
  const size = box.getSize(new Vector3()).length();
  camera.near = size / 500;
  camera.far = size * 20;
  // From above and to the south, steep enough to see over the near walls.
  camera.position.copy(centre).add(new Vector3(0.15, 1.0, 0.5).multiplyScalar(size * 0.85));
  controls.target.copy(centre);
  camera.updateProjectionMatrix();
  controls.update();
  open.framed = true;
}

function updateCut() {
  if (!open.level) return;
  const box = new Box3().setFromObject(open.level);
  const height = box.min.y + Number($('cut').value) * (box.max.y - box.min.y);
  cutPlane.constant = box.isEmpty() ? 1e9 : height;
  render();
}

// Loads (or, after a placement, reloads) the open scene's level and probes, keeping the camera.
async function loadOpen() {
  version++;
  const name = open.name;
  const [file] = await Promise.all([loadProbes(name), loadLevel(name)]);
  if (name !== open.name) return;
  if (!open.framed) frame();
  updateCut();
  showProbes(file);
  showFigures();
  view.ready = true;
  const count = file ? `${view.instances} probes` : 'no probe file yet';
  $('status').textContent = count;
  $('status').dataset.instances = String(view.instances);
  document.title = `lpnnd: ${name}, ${count}`;
  render();
}

// One load at a time, and one more if events arrived during it.
let loading = null, again = false;
async function reload() {
  if (loading) {
    again = true;
    return loading;
  }
  loading = (async () => {
    do {
      again = false;
      await loadOpen();
    } while (again);
  })().catch(report).finally(() => (loading = null));
  return loading;
}

function openScene(entry) {
  if (open.name === entry.name) return;
  Object.assign(open, { name: entry.name, path: entry.path, file: null, previous: null, change: null, framed: false, exposed: false });
  view.lastChange = null;
  $('scene-name').textContent = entry.name;
  for (const li of $('scenes').children) li.classList.toggle('open', li.dataset.name === entry.name);
  reload();
}

// ---- The scene list and the figures ----

let list = { scenes: [] };
const formatMs = (ms) => (ms >= 1000 ? `${(ms / 1000).toFixed(2)} s` : `${ms.toFixed(0)} ms`);

function showList() {
  const ul = $('scenes');
  ul.replaceChildren(
    ...list.scenes.map((entry) => {
      const li = document.createElement('li');
      li.dataset.name = entry.name;
      li.classList.toggle('open', entry.name === open.name);
      const state = document.createElement('span');
      state.className = `state ${entry.status.state}`;
      state.textContent = entry.status.state;
      li.append(entry.name, state);
      if (entry.status.error) {
        const error = document.createElement('span');
        error.className = 'error';
        error.textContent = entry.status.error;
        li.append(error);
      }
      li.addEventListener('click', () => (location.hash = encodePath(entry.name)));
      return li;
    }),
  );
}

function showFigures() {
  const entry = list.scenes.find((s) => s.name === open.name);
  $('show-eval').disabled = !entry?.eval;
  $('eval-state').textContent = { current: '', stale: '(measured on an older probe set)' }[entry?.eval] ?? '(run lpnnd eval)';
  const placed = entry?.status.placed;
  const file = open.file;
  const rows = [];
  if (file) {
    rows.push(['probes', file.probes.length], ['ELPs', file.elps.total], ['valid ELPs', file.elps.valid], ['inside geometry', file.elps.inside_geometry], ['method', file.method?.name ?? '']);
  }
  // The daemon's event says what the last edit cost; a probe file alone says what its run took.
  const timings = placed?.timings_ms ?? file?.run?.timings_ms ?? {};
  if (placed) {
    rows.push(['cells re-traced', `${placed.cells_retraced} of ${placed.cells}`], ['rays traced', `${placed.rays_traced} of ${placed.rays}`], ['ELPs re-shaded', placed.elps_reshaded]);
  }
  for (const [stage, ms] of Object.entries(timings)) rows.push([stage, formatMs(ms)]);
  // What `lpnnd report accuracy` measured for this scene, where it wrote its plots beside it.
  $('plots').replaceChildren(
    ...(entry?.plots ?? []).map((kind) => {
      const link = document.createElement('a');
      link.href = `/plots/${kind}/${encodePath(entry.name)}`;
      link.target = '_blank';
      const image = document.createElement('img');
      image.src = link.href;
      image.alt = `${kind} plot of ${entry.name}`;
      link.append(image);
      return link;
    }),
  );
  $('figures').replaceChildren(
    ...rows.flatMap(([name, value]) => {
      const dt = document.createElement('dt');
      dt.textContent = name;
      const dd = document.createElement('dd');
      dd.textContent = String(value);
      return [dt, dd];
    }),
  );
}

async function refreshList() {
  const response = await fetch('/api/scenes');
  list = await response.json();
  showList();
  showFigures();
}

function openFromHash() {
  const wanted = decodeURIComponent(location.hash.slice(1));
  const entry = list.scenes.find((s) => s.name === wanted) ?? (list.scenes.length ? list.scenes[0] : null);
  if (entry) openScene(entry);
  else $('status').textContent = 'No scenes in the folder yet';
}

// ---- Controls ----

document.querySelectorAll('input[name=shading]').forEach((radio) =>
  radio.addEventListener('change', () => {
    probeMaterial.uniforms.byScore.value = radio.value === 'score' && radio.checked ? 1 : 0;
    render();
  }),
);
$('exposure').addEventListener('input', updateExposure);
$('size').addEventListener('input', updateSizes);
$('cut').addEventListener('input', updateCut);
$('show-tetra').addEventListener('change', () => {
  if (open.edges) open.edges.visible = $('show-tetra').checked;
  render();
});
$('show-inside').addEventListener('change', () => showInside().catch(report));
$('show-eval').addEventListener('change', () => showEval().catch(report));
$('show-changes').addEventListener('change', () => {
  if (open.markers) open.markers.visible = $('show-changes').checked;
  render();
});
$('change-threshold').addEventListener('change', () => {
  if (open.file) compareWithPrevious();
  updateSizes();
});
window.addEventListener('hashchange', openFromHash);

// ---- Live: the daemon's events ----

const events = new EventSource('/api/events');
events.onmessage = async (message) => {
  const event = JSON.parse(message.data);
  await refreshList();
  if (event.event === 'placed' && event.scene === open.path) reload();
};

updateExposure();
await refreshList();
openFromHash();
