// SECAD report viewer: the input and the reconstruction side by side in one WebGL canvas (two
// scissored viewports sharing one camera, so orbiting shows both from the same angle), one colour
// and one visibility toggle per primitive of the reconstruction. Everything it needs is inlined in
// the page: three.js through the import map, the GLB files as base64 in #secad-data.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';

const PALETTE = [0x4e79a7, 0xf28e2b, 0xe15759, 0x76b7b2, 0x59a14f, 0xedc948, 0xb07aa1, 0xff9da7,
  0x9c755f, 0xbab0ac];
const INPUT_COLOUR = 0xb8bcc4;
const POINTS_COLOUR = 0x5a6270;

function setStatus(text) {
  document.body.dataset.viewerStatus = text;
  const line = document.getElementById('viewer-status');
  if (line) line.textContent = text === 'ready' ? '' : text;
}

function base64ToArrayBuffer(text) {
  const binary = atob(text);
  const bytes = new Uint8Array(binary.length);
  for (let i = 0; i < binary.length; i += 1) bytes[i] = binary.charCodeAt(i);
  return bytes.buffer;
}

function parseGlb(loader, base64) {
  return new Promise((resolve, reject) => loader.parse(base64ToArrayBuffer(base64), '', resolve, reject));
}

// The parts to toggle: the children of the scene root, or of its single child when the exporter
// wrapped everything in one node.
function primitiveNodes(root) {
  let parent = root;
  while (parent.children.length === 1 && parent.children[0].children.length > 0) parent = parent.children[0];
  return parent.children.length > 0 ? parent.children : [parent];
}

// A lit, double-sided material for each mesh of `object`. Per-vertex colours of the GLB (the CAD
// exporter colours each primitive) are kept; a mesh without them gets `colour`. Returns the CSS
// colour it shows, for the toggle's swatch.
function paint(object, colour, keepVertexColours = true) {
  let shown = new THREE.Color(colour);
  object.traverse((child) => {
    if (child.isPoints) {
      // A scanned input: a fixed size on screen, darker than a surface so that it shows on the background.
      child.material = new THREE.PointsMaterial({ color: POINTS_COLOUR, size: 2, sizeAttenuation: false });
      return;
    }
    if (!child.isMesh) return;
    const colours = keepVertexColours ? child.geometry.getAttribute('color') : undefined;
    child.material = new THREE.MeshStandardMaterial({
      color: colours ? 0xffffff : colour, vertexColors: Boolean(colours), metalness: 0.05, roughness: 0.6,
      side: THREE.DoubleSide, polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
    });
    if (!colours) return;
    // trimesh writes the sRGB bytes of the colour into COLOR_0, which glTF reads as linear: convert
    // them once so that the primitive shows in the colour the exporter chose.
    const converted = new THREE.Color();
    for (let i = 0; i < colours.count; i += 1) {
      converted.setRGB(colours.getX(i), colours.getY(i), colours.getZ(i), THREE.SRGBColorSpace);
      if (i === 0) shown = converted.clone();
      colours.setXYZ(i, converted.r, converted.g, converted.b);
    }
    colours.needsUpdate = true;
  });
  return `#${shown.getHexString()}`;
}

function makeScene() {
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xf4f5f7);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8f99, 2.0));
  const key = new THREE.DirectionalLight(0xffffff, 1.6);
  key.position.set(1.5, 2.0, 2.5);
  scene.add(key);
  return scene;
}

async function main() {
  const data = JSON.parse(document.getElementById('secad-data').textContent);
  const canvas = document.getElementById('viewer');
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setScissorTest(true);

  const loader = new GLTFLoader();
  const panes = [];
  if (data.input_glb) panes.push({ title: 'input', glb: data.input_glb, isInput: true });
  if (data.model_glb) panes.push({ title: 'reconstruction', glb: data.model_glb, isInput: false });
  if (panes.length === 0) throw new Error('no GLB to show');
  for (const pane of panes) {
    pane.gltf = await parseGlb(loader, pane.glb);
    pane.scene = makeScene();
    pane.scene.add(pane.gltf.scene);
  }

  // Both shapes are drawn in one frame, centred on the input's box, so a reconstruction that is off
  // in place or size looks off; the scale fits the larger of the two in view.
  const centre = new THREE.Box3().setFromObject(panes[0].gltf.scene).getCenter(new THREE.Vector3());
  let extent = 0;
  for (const pane of panes) {
    const box = new THREE.Box3().setFromObject(pane.gltf.scene);
    const reach = new THREE.Vector3().subVectors(box.max, centre).max(new THREE.Vector3().subVectors(centre, box.min));
    extent = Math.max(extent, 2 * reach.x, 2 * reach.y, 2 * reach.z);
  }
  extent = extent || 1;
  for (const pane of panes) {
    pane.gltf.scene.position.sub(centre);
    const holder = new THREE.Group();
    holder.scale.setScalar(1 / extent);
    pane.scene.remove(pane.gltf.scene);
    holder.add(pane.gltf.scene);
    pane.scene.add(holder);
  }

  const toggles = document.getElementById('primitive-toggles');
  for (const pane of panes) {
    if (pane.isInput) {
      paint(pane.gltf.scene, INPUT_COLOUR, false);
      continue;
    }
    primitiveNodes(pane.gltf.scene).forEach((node, index) => {
      const colour = paint(node, PALETTE[index % PALETTE.length]);
      if (!toggles) return;
      const label = document.createElement('label');
      const box = document.createElement('input');
      box.type = 'checkbox';
      box.checked = true;
      box.dataset.primitive = String(index);
      box.addEventListener('change', () => { node.visible = box.checked; render(); });
      const swatch = document.createElement('span');
      swatch.className = 'swatch';
      swatch.style.background = colour;
      label.append(box, swatch, document.createTextNode(node.name || `primitive ${index}`));
      toggles.append(label);
    });
  }

  // The GLBs hold the STEP's own coordinates (CAD convention: Z up), not glTF's Y-up.
  const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
  camera.up.set(0, 0, 1);
  camera.position.set(2.2, -1.8, 1.5);  // far enough for a unit cube seen corner-on
  const controls = new OrbitControls(camera, canvas);
  controls.target.set(0, 0, 0);
  controls.update();

  function render() {
    const width = canvas.clientWidth;
    const height = canvas.clientHeight;
    if (canvas.width !== Math.floor(width * renderer.getPixelRatio())
        || canvas.height !== Math.floor(height * renderer.getPixelRatio())) {
      renderer.setSize(width, height, false);
    }
    const paneWidth = width / panes.length;
    camera.aspect = paneWidth / height;
    camera.updateProjectionMatrix();
    panes.forEach((pane, index) => {
      renderer.setViewport(index * paneWidth, 0, paneWidth, height);
      renderer.setScissor(index * paneWidth, 0, paneWidth, height);
      renderer.render(pane.scene, camera);
    });
  }
  controls.addEventListener('change', render);
  window.addEventListener('resize', render);
  document.querySelectorAll('.pane-title').forEach((element, index) => {
    element.textContent = panes[index] ? panes[index].title : '';
  });
  render();
  setStatus('ready');
}

main().catch((error) => {
  setStatus(`error: ${error && error.message ? error.message : error}`);
  console.error(error);
});
