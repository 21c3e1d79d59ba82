// The report's 3D player: one line's .glb (lipsync.gltf_export) in a three.js canvas, its
// morph-target animation driven by the line's audio clock, orbit controls.
//
// Bundled with three.js into one classic script (player/dist/player.js, `npm run build`), which
// the report page loads on the first click: a page opened from disk (file:) may load classic
// scripts beside it, but not ES modules or, with fetch, the .glb itself. From disk the player
// therefore loads the .glb's script twin (<stem>.glb.js, lipsync.player), which hands the same
// bytes to window.lipsyncGlbLoaded; from a web server it fetches the .glb.
import {
  AmbientLight, AnimationMixer, Box3, Color, DirectionalLight, HemisphereLight, PerspectiveCamera, Scene,
  SRGBColorSpace, Vector3, WebGLRenderer,
} from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

const BACKGROUND = 0x242a33;

function decodeBase64(text) {
  const bytes = atob(text);
  const out = new Uint8Array(bytes.length);
  for (let i = 0; i < bytes.length; i++) out[i] = bytes.charCodeAt(i);
  return out.buffer;
}

// The .glb's bytes: from its script twin on file: pages, else fetched.
function loadBytes(glbUrl, scriptUrl) {
  if (location.protocol !== "file:" || !scriptUrl) {
    return fetch(glbUrl).then((r) => {
      if (!r.ok) throw new Error(`${glbUrl}: HTTP ${r.status}`);
      return r.arrayBuffer();
    });
  }
  return new Promise((resolve, reject) => {
    const script = document.createElement("script");
    script.src = scriptUrl;
    script.lipsyncResolve = (b64) => resolve(decodeBase64(b64));
    script.onerror = () => reject(new Error(`cannot load ${scriptUrl}`));
    document.head.appendChild(script);
  });
}

window.lipsyncGlbLoaded = function (script, b64) {
  if (script && script.lipsyncResolve) script.lipsyncResolve(b64);
};

// World bounds of the vertices a morph target moves by over a tenth of the largest move of all.
function movingBox(root) {
  const box = new Box3();
  const p = new Vector3();
  const meshes = [];
  root.updateMatrixWorld(true);
  root.traverse((mesh) => { if (mesh.isMesh && mesh.geometry.morphAttributes.position) meshes.push(mesh); });
  const length = (t, i) => Math.hypot(t.getX(i), t.getY(i), t.getZ(i));
  let top = 0;
  for (const mesh of meshes) {
    for (const t of mesh.geometry.morphAttributes.position) for (let i = 0; i < t.count; i++) top = Math.max(top, length(t, i));
  }
  for (const mesh of meshes) {
    const base = mesh.geometry.attributes.position;
    for (const t of mesh.geometry.morphAttributes.position) {
      for (let i = 0; i < t.count; i++) {
        if (top > 0 && length(t, i) > 0.1 * top) box.expandByPoint(p.fromBufferAttribute(base, i).applyMatrix4(mesh.matrixWorld));
      }
    }
  }
  return box.isEmpty() ? null : box;
}

// Open the player in `element` (data-glb, data-script); `startTime` seconds shown first.
async function open(element, startTime = 0) {
  if (element.lipsyncPlayer) return element.lipsyncPlayer;
  const glbUrl = new URL(element.dataset.glb, location.href).href;
  const size = Number(element.dataset.size || 320);
  element.dataset.state = "loading";
  const bytes = await loadBytes(glbUrl, element.dataset.script && new URL(element.dataset.script, location.href).href);
  const gltf = await new GLTFLoader().parseAsync(bytes, glbUrl.slice(0, glbUrl.lastIndexOf("/") + 1));

  const renderer = new WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setSize(size, size);
  renderer.outputColorSpace = SRGBColorSpace;
  const canvas = renderer.domElement;
  canvas.className = "player-canvas";
  const scene = new Scene();
  scene.background = new Color(BACKGROUND);
  scene.add(gltf.scene);
  scene.add(new HemisphereLight(0xffffff, 0x404050, 1.2));
  scene.add(new AmbientLight(0xffffff, 0.25));
  const key = new DirectionalLight(0xffffff, 2.0);
  key.position.set(0.4, 0.6, 1.0);
  scene.add(key);

  // frame what moves (the mouth and jaw; a head with shoulders would leave it small) with a
  // margin, seen from the front: lipsync characters look down +Z
  const box = new Box3().setFromObject(gltf.scene);
  const moving = movingBox(gltf.scene) || box;
  const centre = moving.getCenter(new Vector3());
  const extent = moving.getSize(new Vector3());
  const span = box.getSize(new Vector3()).length();
  const camera = new PerspectiveCamera(30, 1, span / 100, span * 10);
  const distance = (0.7 * Math.max(extent.x, extent.y)) / Math.tan((15 * Math.PI) / 180);
  camera.position.set(centre.x, centre.y, box.max.z + distance);
  const controls = new OrbitControls(camera, canvas);
  controls.target.copy(centre);
  controls.update();
  key.target = gltf.scene;

  const mixer = new AnimationMixer(gltf.scene);
  const clip = gltf.animations[0];
  if (clip) mixer.clipAction(clip).play();
  const extras = gltf.userData || {};
  const audio = document.createElement("audio");
  audio.controls = true;
  audio.preload = "auto";
  if (extras.audio) audio.src = new URL(extras.audio, glbUrl).href;
  audio.currentTime = startTime;
  const status = document.createElement("div");
  status.className = "player-status";

  let shown = -1;
  function frame() {
    const t = Math.min(audio.currentTime, clip ? clip.duration : 0);
    mixer.setTime(t);
    controls.update();
    renderer.render(scene, camera);
    if (Math.abs(t - shown) > 1e-4) {
      shown = t;
      element.dataset.time = t.toFixed(3);
      status.textContent = `${t.toFixed(2)} s / ${(clip ? clip.duration : 0).toFixed(2)} s`;
    }
  }
  renderer.setAnimationLoop(frame);
  element.replaceChildren(canvas, audio, status);
  frame();
  const rect = canvas.getBoundingClientRect();
  element.dataset.rect = [rect.left + scrollX, rect.top + scrollY, rect.width, rect.height].map(Math.round).join(",");
  element.dataset.frames = String(extras.frames ?? "");
  element.dataset.state = "ready";
  element.lipsyncPlayer = { renderer, scene, camera, mixer, audio, gltf, frame };
  return element.lipsyncPlayer;
}

window.lipsyncPlayer = { open };
