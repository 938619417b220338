// What report.html's 3D view (src/register/report3d.js) takes from three.js. build.sh bundles
// this with esbuild into one minified classic script that defines the global THREE: Chromium
// refuses ES modules on file:// pages, classic scripts load.
export {
  WebGLRenderer,
  Scene,
  PerspectiveCamera,
  Group,
  Mesh,
  MeshLambertMaterial,
  HemisphereLight,
  DirectionalLight,
  Color,
  Box3,
  Vector3,
  Sphere,
  DoubleSide,
} from 'three';
export { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
export { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
