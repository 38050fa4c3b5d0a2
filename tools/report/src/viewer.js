// The sequence viewer: the scene and object GLBs and the SMPL-X body skinned in the page
// (linear blend skinning of the shaped template; the model's pose correctives are left out).
import * as THREE from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { load, unpack } from './data.js';

const SKIN = [0.60, 0.36, 0.25]; // linear RGB
const SCENE_PEN = [0.90, 0.10, 0.10];
const OBJECT_PEN = [0.85, 0.10, 0.85];

let bodyModel = null;
async function body() {
  if (bodyModel) return bodyModel;
  const b = await load('body');
  const [template, faces, shapedirs, jshape, offsets, joints, weights] = await Promise.all(
    [b.template, b.faces, b.shapedirs, b.joint_shapedirs, b.skin_offsets, b.skin_joints, b.skin_weights].map(unpack));
  bodyModel = { ...b, template, faces, shapedirs, jshape, offsets, sjoints: joints, sweights: weights };
  return bodyModel;
}

const sceneCache = new Map();
async function sceneData(file) {
  if (!sceneCache.has(file)) {
    sceneCache.set(file, (async () => {
      const d = await load(file);
      const glb = await unpack(d.glb);
      const bits = d.occupancy ? await unpack(d.occupancy.bits) : null;
      const sdf = d.sdf ? await unpack(d.sdf.values) : null;
      return { ...d, glbBytes: glb, bits, sdfValues: sdf };
    })());
  }
  return sceneCache.get(file);
}

function parseGlb(bytes) {
  const loader = new GLTFLoader();
  const buf = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
  return new Promise((resolve, reject) => loader.parse(buf, '', (g) => resolve(g.scene), reject));
}

/** The pose values of every frame: int16 steps stored as frame-to-frame differences. */
export function decodePose(deltas, step) {
  const acc = new Int16Array(deltas.length);
  for (let i = 0; i < deltas.length; i++) acc[i] = i < 165 ? deltas[i] : (acc[i - 165] + deltas[i]) << 16 >> 16;
  const out = new Float32Array(acc.length);
  for (let i = 0; i < acc.length; i++) out[i] = acc[i] * step;
  return out;
}

function rodrigues(x, y, z, out) {
  const a = Math.hypot(x, y, z);
  if (a < 1e-12) { out.set([1, 0, 0, 0, 1, 0, 0, 0, 1]); return; }
  const kx = x / a, ky = y / a, kz = z / a, c = Math.cos(a), s = Math.sin(a), t = 1 - c;
  out[0] = c + kx * kx * t; out[1] = kx * ky * t - kz * s; out[2] = kx * kz * t + ky * s;
  out[3] = ky * kx * t + kz * s; out[4] = c + ky * ky * t; out[5] = ky * kz * t - kx * s;
  out[6] = kz * kx * t - ky * s; out[7] = kz * ky * t + kx * s; out[8] = c + kz * kz * t;
}

/** The body of one sequence: shaped rest vertices and joints, and skinning per frame. */
export class Skinner {
  constructor(m, betas, pose, transl, frames) {
    this.m = m; this.pose = pose; this.transl = transl; this.frames = frames;
    const nv = m.vertices, nj = m.joints, nb = m.betas;
    const beta = new Float32Array(nb);
    for (let k = 0; k < nb && k < betas.length; k++) beta[k] = betas[k];
    this.rest = new Float32Array(nv * 3);
    for (let i = 0; i < nv * 3; i++) {
      let v = m.template[i];
      for (let k = 0; k < nb; k++) v += m.shapedirs[i * nb + k] * beta[k];
      this.rest[i] = v;
    }
    this.J = new Float32Array(nj * 3);
    for (let i = 0; i < nj * 3; i++) {
      let v = m.joint_template[i];
      for (let k = 0; k < nb; k++) v += m.jshape[i * nb + k] * beta[k];
      this.J[i] = v;
    }
    this.A = new Float32Array(nj * 12);
    this.G = new Float32Array(nj * 12);
    this.R = new Float32Array(9);
  }
  /** Joint transforms of frame f (A_j = G_j with the rest joint removed), row-major 3x4. */
  transforms(f) {
    const { m, J, G, A, R } = this, nj = m.joints, p = this.pose, o = f * 165;
    for (let j = 0; j < nj; j++) {
      rodrigues(p[o + 3 * j], p[o + 3 * j + 1], p[o + 3 * j + 2], R);
      const par = m.parents[j];
      const t = [J[3 * j], J[3 * j + 1], J[3 * j + 2]];
      if (par >= 0) { t[0] -= J[3 * par]; t[1] -= J[3 * par + 1]; t[2] -= J[3 * par + 2]; }
      const g = 12 * j;
      if (par < 0) {
        for (let r = 0; r < 3; r++) { G[g + 4 * r] = R[3 * r]; G[g + 4 * r + 1] = R[3 * r + 1]; G[g + 4 * r + 2] = R[3 * r + 2]; G[g + 4 * r + 3] = t[r]; }
      } else {
        const q = 12 * par;
        for (let r = 0; r < 3; r++) {
          for (let c = 0; c < 3; c++) G[g + 4 * r + c] = G[q + 4 * r] * R[c] + G[q + 4 * r + 1] * R[3 + c] + G[q + 4 * r + 2] * R[6 + c];
          G[g + 4 * r + 3] = G[q + 4 * r] * t[0] + G[q + 4 * r + 1] * t[1] + G[q + 4 * r + 2] * t[2] + G[q + 4 * r + 3];
        }
      }
    }
    for (let j = 0; j < nj; j++) {
      const g = 12 * j;
      for (let r = 0; r < 3; r++) {
        A[g + 4 * r] = G[g + 4 * r]; A[g + 4 * r + 1] = G[g + 4 * r + 1]; A[g + 4 * r + 2] = G[g + 4 * r + 2];
        A[g + 4 * r + 3] = G[g + 4 * r + 3] - (G[g + 4 * r] * J[3 * j] + G[g + 4 * r + 1] * J[3 * j + 1] + G[g + 4 * r + 2] * J[3 * j + 2]);
      }
    }
    return A;
  }
  /** Posed vertices of frame f into out (Float32Array of 3V). */
  skin(f, out) {
    const A = this.transforms(f), m = this.m, rest = this.rest, nv = m.vertices;
    const tx = this.transl[3 * f], ty = this.transl[3 * f + 1], tz = this.transl[3 * f + 2];
    for (let v = 0; v < nv; v++) {
      const x = rest[3 * v], y = rest[3 * v + 1], z = rest[3 * v + 2];
      let X = 0, Y = 0, Z = 0;
      for (let k = m.offsets[v]; k < m.offsets[v + 1]; k++) {
        const w = m.sweights[k], a = 12 * m.sjoints[k];
        X += w * (A[a] * x + A[a + 1] * y + A[a + 2] * z + A[a + 3]);
        Y += w * (A[a + 4] * x + A[a + 5] * y + A[a + 6] * z + A[a + 7]);
        Z += w * (A[a + 8] * x + A[a + 9] * y + A[a + 10] * z + A[a + 11]);
      }
      out[3 * v] = X + tx; out[3 * v + 1] = Y + ty; out[3 * v + 2] = Z + tz;
    }
    return out;
  }
}

function occupied(scene, x, y, z) {
  const o = scene.occupancy; if (!o || !scene.bits) return false;
  const i = Math.floor((x - o.min[0]) / o.spacing), j = Math.floor((y - o.min[1]) / o.spacing), k = Math.floor((z - o.min[2]) / o.spacing);
  if (i < 0 || j < 0 || k < 0 || i >= o.dims[0] || j >= o.dims[1] || k >= o.dims[2]) return false;
  const n = (k * o.dims[1] + j) * o.dims[0] + i;
  return (scene.bits[n >> 3] >> (n & 7)) & 1;
}

function sdfSample(obj, x, y, z) {
  const g = obj.sdf, v = obj.sdfValues; if (!g || !v) return 1;
  const d = g.dims, f = [(x - g.min[0]) / g.spacing, (y - g.min[1]) / g.spacing, (z - g.min[2]) / g.spacing];
  for (let k = 0; k < 3; k++) if (f[k] < 0 || f[k] > d[k] - 1) return 1;
  const i = Math.min(Math.floor(f[0]), d[0] - 2), j = Math.min(Math.floor(f[1]), d[1] - 2), k = Math.min(Math.floor(f[2]), d[2] - 2);
  const u = f[0] - i, w = f[1] - j, t = f[2] - k;
  const at = (a, b, c) => v[((k + c) * d[1] + (j + b)) * d[0] + (i + a)];
  const c00 = at(0, 0, 0) * (1 - u) + at(1, 0, 0) * u, c10 = at(0, 1, 0) * (1 - u) + at(1, 1, 0) * u;
  const c01 = at(0, 0, 1) * (1 - u) + at(1, 0, 1) * u, c11 = at(0, 1, 1) * (1 - u) + at(1, 1, 1) * u;
  return (c00 * (1 - w) + c10 * w) * (1 - t) + (c01 * (1 - w) + c11 * w) * t;
}

export class Viewer {
  constructor(canvas, { onFrame } = {}) {
    this.canvas = canvas;
    this.onFrame = onFrame || (() => {});
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xeef1f5);
    this.camera = new THREE.PerspectiveCamera(50, canvas.width / canvas.height, 0.05, 200);
    this.camera.up.set(0, 0, 1);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.0));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, -4, 8);
    this.scene.add(sun);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener('change', () => this.render());
    this.frame = 0; this.frames = 0; this.playing = false; this.speed = 1; this.fps = 30;
    this.group = null;
    this._tick = this._tick.bind(this);
  }

  dispose() {
    this.playing = false;
    this.controls.dispose();
    this.renderer.dispose();
  }

  /** Loads a sequence payload with its scene and object; computes the per-frame metrics. */
  async open(seq, sceneFile, objectFile) {
    this.seq = seq;
    const group = new THREE.Group();
    const [scene, object] = await Promise.all([
      sceneFile ? sceneData(sceneFile) : null,
      objectFile ? sceneData(objectFile) : null,
    ]);
    this.sceneInfo = scene; this.objectInfo = object;
    if (scene) {
      const mesh = await parseGlb(scene.glbBytes);
      // A decimated copy carries no colours and its triangles' winding is not consistent
      // enough for smooth normals: drawn in one grey with face normals.
      if (/collision\.glb$/.test(scene.mesh || '')) {
        mesh.traverse((n) => { if (n.isMesh) n.material = new THREE.MeshStandardMaterial({ color: 0xb8bcc4, flatShading: true }); });
      }
      group.add(mesh);
    }
    const pose = seq.object_pose || { translation: [0, 0, 0], yaw: 0 };
    this.objPose = pose;
    if (object) {
      const o = await parseGlb(object.glbBytes);
      // The grasped object in one bright colour, so that it stands out in its scene.
      o.traverse((n) => { if (n.isMesh) n.material = new THREE.MeshStandardMaterial({ color: 0xff9a1f, roughness: 0.5 }); });
      const holder = new THREE.Group();
      holder.add(o);
      holder.position.set(...pose.translation);
      holder.rotation.z = pose.yaw;
      // The resting pose's tilt turns the object about its origin before the yaw.
      if (pose.tilt) o.quaternion.set(...pose.tilt);
      group.add(holder);
    }
    group.traverse((n) => {
      if (!n.isMesh) return;
      if (!n.geometry.attributes.normal) n.geometry.computeVertexNormals();
      if (n.material) n.material.side = THREE.DoubleSide;
    });
    this.series = [];
    this.frames = 0;
    const m = seq.motion;
    let hasBody = false;
    if (m && window.MOGRAS_RUN.body) {
      const model = await body();
      const poseQ = await unpack(m.pose);
      const transl = await unpack(m.transl);
      const n = m.frames;
      const poseF = decodePose(poseQ, m.pose_step);
      this.skinner = new Skinner(model, m.betas, poseF, transl, n);
      this.frames = n; this.fps = m.fps || 30;
      const geo = new THREE.BufferGeometry();
      this.positions = new Float32Array(model.vertices * 3);
      this.colors = new Float32Array(model.vertices * 3);
      geo.setAttribute('position', new THREE.BufferAttribute(this.positions, 3));
      geo.setAttribute('color', new THREE.BufferAttribute(this.colors, 3));
      geo.setIndex(new THREE.BufferAttribute(model.faces, 1));
      this.bodyGeo = geo;
      const mesh = new THREE.Mesh(geo, new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.7, side: THREE.DoubleSide }));
      mesh.frustumCulled = false;
      group.add(mesh);
      this.computeSeries();
      hasBody = true;
    }
    if (this.group) this.scene.remove(this.group);
    this.group = group;
    this.scene.add(group);
    this.frameCamera(hasBody);
    this.setFrame(0);
    return { frames: this.frames, series: this.series, hasBody };
  }

  /** Per frame: share of body vertices in occupied scene voxels and inside the object, root step. */
  computeSeries() {
    const sk = this.skinner, nv = sk.m.vertices, n = this.frames, buf = new Float32Array(nv * 3);
    const scenePen = new Float32Array(n), objPen = new Float32Array(n), step = new Float32Array(n);
    this.penFlags = new Uint8Array(n * nv);
    const { translation: t, yaw } = this.objPose;
    const cy = Math.cos(yaw), sy = Math.sin(yaw);
    // Into the object's own frame: the yaw undone, then the tilt (its conjugate applied).
    const untilt = this.objPose.tilt ? new THREE.Quaternion(...this.objPose.tilt).conjugate() : null;
    const q = new THREE.Vector3();
    for (let f = 0; f < n; f++) {
      sk.skin(f, buf);
      let a = 0, b = 0;
      for (let v = 0; v < nv; v++) {
        const x = buf[3 * v], y = buf[3 * v + 1], z = buf[3 * v + 2];
        let flag = 0;
        if (this.sceneInfo && occupied(this.sceneInfo, x, y, z)) { a++; flag = 1; }
        if (this.objectInfo) {
          const dx = x - t[0], dy = y - t[1], dz = z - t[2];
          q.set(cy * dx + sy * dy, -sy * dx + cy * dy, dz);
          if (untilt) q.applyQuaternion(untilt);
          if (sdfSample(this.objectInfo, q.x, q.y, q.z) < 0) { b++; flag = 2; }
        }
        this.penFlags[f * nv + v] = flag;
      }
      scenePen[f] = (100 * a) / nv; objPen[f] = (100 * b) / nv;
      if (f > 0) {
        const T = sk.transl;
        step[f] = 100 * Math.hypot(T[3 * f] - T[3 * f - 3], T[3 * f + 1] - T[3 * f - 2], T[3 * f + 2] - T[3 * f - 1]);
      }
    }
    this.series = [
      { name: 'scene pen. %', key: 'scene', values: Array.from(scenePen), color: '#d62728' },
      { name: 'object pen. %', key: 'object', values: Array.from(objPen), color: '#b0b' },
      { name: 'root step cm', key: 'step', values: Array.from(step), color: '#1f77b4' },
    ];
  }

  /** The frame a rejection points at: the worst frame of the metric its reason names. */
  failFrame(reason) {
    if (!this.frames) return null;
    const r = (reason || '').toLowerCase();
    const pick = (key) => {
      const s = this.series.find((x) => x.key === key);
      let best = 0;
      s.values.forEach((v, i) => { if (v > s.values[best]) best = i; });
      return best;
    };
    if (/scene.penetration/.test(r)) return { frame: pick('scene'), label: 'worst scene penetration' };
    if (/object.penetration/.test(r)) return { frame: pick('object'), label: 'worst object penetration' };
    if (/root.step|teleport/.test(r)) return { frame: pick('step'), label: 'largest root step' };
    // Metrics over the whole motion without a per-frame series here.
    if (/jerk|skate|floor|contact/.test(r)) return null;
    return { frame: this.frames - 1, label: 'last frame (where the walk meets the grasp)' };
  }

  frameCamera(hasBody) {
    const box = new THREE.Box3();
    if (hasBody) {
      const sk = this.skinner, T = sk.transl;
      for (let f = 0; f < this.frames; f++) box.expandByPoint(new THREE.Vector3(T[3 * f], T[3 * f + 1], T[3 * f + 2]));
      box.expandByScalar(1.0);
    } else {
      box.setFromObject(this.group);
    }
    const c = box.getCenter(new THREE.Vector3());
    const size = box.getSize(new THREE.Vector3()).length() || 5;
    this.controls.target.copy(c);
    this.camera.position.set(c.x - 0.6 * size, c.y - 0.9 * size, c.z + 0.8 * size);
    this.camera.near = size / 200; this.camera.far = size * 20;
    this.camera.updateProjectionMatrix();
    this.controls.update();
  }

  /** Moves the camera close to the body of the current frame, keeping the view direction. */
  focusBody() {
    if (!this.skinner) return;
    const box = new THREE.Box3().setFromBufferAttribute(this.bodyGeo.attributes.position);
    const c = box.getCenter(new THREE.Vector3());
    const size = Math.max(box.getSize(new THREE.Vector3()).length(), 0.5);
    const dir = this.camera.position.clone().sub(this.controls.target).normalize();
    this.controls.target.copy(c);
    this.camera.position.copy(c).addScaledVector(dir, 1.6 * size);
    this.controls.update();
    this.render();
  }

  setFrame(f) {
    this.frame = Math.max(0, Math.min(f, Math.max(this.frames - 1, 0)));
    if (this.skinner) {
      this.skinner.skin(this.frame, this.positions);
      const nv = this.skinner.m.vertices, flags = this.penFlags;
      for (let v = 0; v < nv; v++) {
        const c = flags[this.frame * nv + v] === 1 ? SCENE_PEN : flags[this.frame * nv + v] === 2 ? OBJECT_PEN : SKIN;
        this.colors[3 * v] = c[0]; this.colors[3 * v + 1] = c[1]; this.colors[3 * v + 2] = c[2];
      }
      this.bodyGeo.attributes.position.needsUpdate = true;
      this.bodyGeo.attributes.color.needsUpdate = true;
      this.bodyGeo.computeVertexNormals();
    }
    this.canvas.dataset.frame = String(this.frame);
    this.render();
    this.onFrame(this.frame);
  }

  render() { this.renderer.render(this.scene, this.camera); }

  play() {
    if (!this.frames || this.playing) return;
    this.playing = true; this._last = performance.now(); this._acc = this.frame;
    requestAnimationFrame(this._tick);
  }
  pause() { this.playing = false; }
  _tick(now) {
    if (!this.playing) return;
    this._acc += ((now - this._last) / 1000) * this.fps * this.speed;
    this._last = now;
    if (this._acc >= this.frames) this._acc %= this.frames; // a slow tick wraps, not restarts
    const f = Math.floor(this._acc);
    if (f !== this.frame) this.setFrame(f);
    requestAnimationFrame(this._tick);
  }
}
