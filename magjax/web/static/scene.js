// The 3D view: SMPL-X skeletons (bones as instanced cylinders, the head a sphere) side by side on a floor,
// orbit and zoom with the mouse (three.js OrbitControls). Joints come as Float32Array [T * 56 * 3] (the 55 joints and the chin), SMPL-X
// axes (y up, z forward, metres). With an SMPL-X model's head mesh (setHeadMesh) a figure whose motion has a face
// track draws its head as that mesh: a SkinnedMesh of two bones (the head, the jaw) whose morph targets are the
// model's expression directions, turned and weighted frame by frame (magjax.web.face_mesh). With an avatar (setAvatar:
// a glTF binary or VRM, three.js's GLTFLoader) a figure whose motion has an avatar track draws that avatar instead, its
// nodes turned frame by frame by the track (the server's retargeting, magjax.web.motions.avatar_track).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/OrbitControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { VRMLoaderPlugin } from '@pixiv/three-vrm';

const COLOURS = [0x2870c8, 0x3ca050, 0xc85028, 0x8a4bc8, 0xc8a028];
const SPACING = 1.1; // metres between figures
const UP = new THREE.Vector3(0, 1, 0);

export class SkeletonScene {
  constructor(container, skeleton) {
    this.container = container;
    this.parents = skeleton.parents;
    this.bones = this.parents.map((p, j) => [p, j]).filter(([p]) => p >= 0);
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    container.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xf4f4f4);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x888888, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.5);
    sun.position.set(2, 4, 3);
    this.scene.add(sun);
    this.scene.add(new THREE.GridHelper(8, 16, 0xbbbbbb, 0xdddddd));
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
    this.camera.position.set(0, 1.3, 4.2);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.target.set(0, 0.95, 0);
    this.controls.update();
    this.figures = [];
    this.headGeometry = null;
    this._m = new THREE.Matrix4();
    this._q = new THREE.Quaternion();
    this._a = new THREE.Vector3();
    this._b = new THREE.Vector3();
    this._d = new THREE.Vector3();
    this._s = new THREE.Vector3();
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
  }

  resize() {
    const w = Math.max(this.container.clientWidth, 1), h = Math.max(this.container.clientHeight, 1);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  // the head mesh figures with a face track draw (app.js's loadHeadMesh), or null
  setHeadMesh(m) {
    if (!m) {
      this.headGeometry = null;
      return;
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(m.rest, 3));
    g.setIndex(new THREE.BufferAttribute(m.triangles, 1));
    const index = new Uint16Array(4 * m.vertices), weight = new Float32Array(4 * m.vertices);
    for (let i = 0; i < m.vertices; i++) {
      index[4 * i + 1] = 1; // bone 0 the head, bone 1 the jaw
      weight[4 * i] = 1 - m.jawWeight[i];
      weight[4 * i + 1] = m.jawWeight[i];
    }
    g.setAttribute('skinIndex', new THREE.Uint16BufferAttribute(index, 4));
    g.setAttribute('skinWeight', new THREE.Float32BufferAttribute(weight, 4));
    g.morphAttributes.position = [];
    for (let k = 0; k < m.expressions; k++) {
      g.morphAttributes.position.push(new THREE.BufferAttribute(m.morphs.subarray(3 * k * m.vertices, 3 * (k + 1) * m.vertices), 3));
    }
    g.morphTargetsRelative = true; // each target is the coefficient's offsets, as the model's expression directions are
    g.computeVertexNormals();
    this.headGeometry = g;
    this.jawOffset = m.jawOffset;
  }

  _faceMesh(material) {
    const head = new THREE.Bone(), jaw = new THREE.Bone();
    jaw.position.set(...this.jawOffset);
    head.add(jaw);
    const mesh = new THREE.SkinnedMesh(this.headGeometry, material);
    mesh.add(head);
    mesh.updateMatrixWorld(true);
    mesh.bind(new THREE.Skeleton([head, jaw]));
    mesh.frustumCulled = false;
    return mesh;
  }

  // the avatar figures with an avatar track draw (app.js: the file's bytes and /api/info's avatar), or null
  setAvatar(buffer, info) {
    this.avatarBuffer = buffer;
    this.avatarInfo = info;
  }

  // each figure with an avatar track gets its own copy of the avatar (parsed again: its nodes in the file's order)
  async attachAvatars() {
    for (const fig of this.figures) {
      if (!this.avatarBuffer || !fig.avatar || fig.avatarRoot) continue;
      const loader = new GLTFLoader();
      loader.register((parser) => new VRMLoaderPlugin(parser)); // a VRM: its MToon materials and its expressions
      const gltf = await loader.parseAsync(this.avatarBuffer.slice(0), '');
      fig.avatarNodes = await gltf.parser.getDependencies('node');
      fig.vrm = gltf.userData.vrm || null;
      if (fig.vrm && fig.vrm.humanoid) fig.vrm.humanoid.autoUpdateHumanBones = false; // the track turns the file's own nodes
      fig.avatarRoot = gltf.scene;
      gltf.scene.traverse((o) => { if (o.isMesh) o.frustumCulled = false; });
      fig.group.add(gltf.scene);
      fig.bones.visible = false;
      fig.head.visible = false;
      if (fig.faceMesh) fig.faceMesh.visible = false;
      fig.avatarPlaced = false; // at the first frame drawn (a live figure has none yet)
    }
  }

  // figures: [{name, joints: Float32Array, frames, face: Float32Array | null, avatar: Float32Array | null}]; each is
  // placed on the floor at its own x.
  setFigures(figures) {
    for (const f of this.figures) {
      this.scene.remove(f.group);
      f.bones.geometry.dispose();
      if (f.avatarRoot) f.avatarRoot.traverse((o) => { if (o.geometry) o.geometry.dispose(); });
    }
    const n = figures.length;
    this.figures = figures.map((fig, i) => {
      const colour = COLOURS[i % COLOURS.length];
      const material = new THREE.MeshStandardMaterial({ color: colour, roughness: 0.6 });
      const bones = new THREE.InstancedMesh(new THREE.CylinderGeometry(1, 1, 1, 8), material, this.bones.length);
      const head = new THREE.Mesh(new THREE.SphereGeometry(0.09, 16, 12), material);
      const group = new THREE.Group();
      group.add(bones, head);
      let faceMesh = null;
      if (this.headGeometry && fig.face) {
        faceMesh = this._faceMesh(new THREE.MeshStandardMaterial({ color: colour, roughness: 0.5 }));
        group.add(faceMesh);
        head.visible = false;
      }
      this.scene.add(group);
      const out = { ...fig, colour, group, bones, head, faceMesh, offset: [0, 0, 0], slot: (i - (n - 1) / 2) * SPACING };
      out.offset = this.placement(fig, i, n);
      return out;
    });
    const width = Math.max(1, n) * SPACING;
    this.camera.position.set(0, 1.25, 2.4 + 1.1 * width);
    this.controls.update();
    return this.figures;
  }

  // x centred on the figure's slot, the root's first-frame x/z removed, the lowest joint of the clip on the floor
  placement(fig, i, n) {
    const j = fig.joints;
    let low = Infinity;
    for (let k = 1; k < j.length; k += 3) low = Math.min(low, j[k]);
    if (!isFinite(low)) low = 0;
    return [(i - (n - 1) / 2) * SPACING - (j.length ? j[0] : 0), -low, -(j.length ? j[2] : 0)];
  }

  // draw figure f at frame t (clamped to the frames it has)
  pose(f, t) {
    const fig = this.figures[f];
    if (!fig || fig.frames < 1) return;
    t = Math.max(0, Math.min(fig.frames - 1, t));
    if (fig.avatarNodes) {
      // the track keys only the nodes the motion moves (avatarInfo.moving, in its order); the rest stay at rest
      const nodes = fig.avatarNodes, moving = this.avatarInfo.moving, n = moving.length, a = fig.avatar;
      const b = t * (4 * n + 3 + this.avatarInfo.expressions.length);
      for (let i = 0; i < n; i++) nodes[moving[i]].quaternion.set(a[b + 4 * i], a[b + 4 * i + 1], a[b + 4 * i + 2], a[b + 4 * i + 3]);
      nodes[this.avatarInfo.hips].position.set(a[b + 4 * n], a[b + 4 * n + 1], a[b + 4 * n + 2]);
      const names = this.avatarInfo.expressions, em = fig.vrm && fig.vrm.expressionManager;
      if (em) {
        names.forEach((name, k) => em.setValue(name, a[b + 4 * n + 3 + k]));
        em.update();
      }
      if (!fig.avatarPlaced) { // the figure's slot, its first frame's hips over it
        fig.avatarRoot.position.set(fig.slot - a[4 * n], 0, -a[4 * n + 2]);
        fig.avatarPlaced = true;
      }
      return;
    }
    const base = t * this.parents.length * 3, j = fig.joints, o = fig.offset;
    const at = (k, v) => v.set(j[base + 3 * k] + o[0], j[base + 3 * k + 1] + o[1], j[base + 3 * k + 2] + o[2]);
    this.bones.forEach(([p, c], i) => {
      at(p, this._a);
      at(c, this._b);
      this._d.subVectors(this._b, this._a);
      const len = Math.max(this._d.length(), 1e-6);
      this._q.setFromUnitVectors(UP, this._d.divideScalar(len));
      const r = c < 22 ? 0.022 : c === 55 ? 0.012 : 0.006; // body bones thick, the jaw (to the chin) middling, fingers thin
      this._m.compose(this._a.add(this._b).multiplyScalar(0.5), this._q, this._s.set(r, len, r));
      fig.bones.setMatrixAt(i, this._m);
    });
    fig.bones.instanceMatrix.needsUpdate = true;
    at(15, fig.head.position);
    fig.head.position.y += 0.06;
    if (fig.faceMesh) {
      const stride = 8 + fig.faceMesh.morphTargetInfluences.length, b = t * stride, q = fig.face;
      at(15, fig.faceMesh.position);
      const [head, jaw] = fig.faceMesh.skeleton.bones;
      head.quaternion.set(q[b], q[b + 1], q[b + 2], q[b + 3]);
      jaw.quaternion.set(q[b + 4], q[b + 5], q[b + 6], q[b + 7]);
      const w = fig.faceMesh.morphTargetInfluences;
      for (let k = 0; k < w.length; k++) w[k] = q[b + 8 + k];
    }
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }
}

export function colourCss(hex) {
  return '#' + hex.toString(16).padStart(6, '0');
}
