// The 3D view of uvtrack's report.html (src/register/report3d.rs writes the page's data and
// includes this file). A classic script: THREE is the global of three.report.min.js.
//
// Every frame's meshes come as a classic script, report/3d/NAME.glb.js, that calls
// uvtrackGlb(name, base64 of NAME.glb): a file:// page may not fetch() the .glb itself.
// One WebGL context draws every view (the player and one per scan) and each view copies
// the picture into its own 2-D canvas, so a long run does not hit the browser's limit on
// WebGL contexts. Views are drawn when they are on screen and something changed.
(function () {
  'use strict';
  const body = document.body;
  const data = JSON.parse(document.getElementById('v3d-data').textContent);
  const frames = data.frames;
  const noteEl = document.getElementById('v3d-note');
  const say = (m) => {
    if (noteEl) noteEl.textContent = m;
  };
  body.dataset.v3d = 'starting';
  if (typeof THREE === 'undefined') {
    console.error('uvtrack 3D view: three.js (report/3d/three.report.min.js) did not load');
    body.dataset.v3d = 'failed';
    return;
  }
  if (frames.length === 0) {
    say('No registered scan to show.');
    body.dataset.v3d = 'ready';
    return;
  }
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch (e) {
    say('This browser gives no WebGL: the 3D view cannot be drawn (' + e.message + ').');
    body.dataset.v3d = 'no-webgl';
    return;
  }
  renderer.setPixelRatio(1);
  const dpr = Math.min(window.devicePixelRatio || 1, 2);

  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x2b2f36);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x50545c, 1.4));
  const sun = new THREE.DirectionalLight(0xffffff, 1.8);
  scene.add(sun);
  scene.add(sun.target);
  const side = THREE.DoubleSide;
  // the registered mesh is pushed back in depth so that the scan, overlaid, wins where the
  // two surfaces coincide
  const offset = { polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 };
  const mats = {
    coloured: new THREE.MeshLambertMaterial(Object.assign({ vertexColors: true, side }, offset)),
    plain: new THREE.MeshLambertMaterial(Object.assign({ color: 0xc8c0b8, side }, offset)),
    scan: new THREE.MeshLambertMaterial({ color: 0x9a9a9a, side }),
    scanGlass: new THREE.MeshLambertMaterial({
      color: 0xb4b4b4, side, transparent: true, opacity: 0.45, depthWrite: false,
    }),
  };

  const ui = {
    slider: document.getElementById('v3d-frame'),
    name: document.getElementById('v3d-frame-name'),
    index: document.getElementById('v3d-frame-index'),
    play: document.getElementById('v3d-play'),
    showReg: document.getElementById('v3d-show-registered'),
    scan: document.getElementById('v3d-scan'),
    colour: document.getElementById('v3d-colour'),
    reset: document.getElementById('v3d-reset'),
  };
  let current = 0;

  // ---- frames: loading and preparing
  const loaded = []; // index -> prepared frame
  const loads = []; // index -> promise
  const failed = []; // index -> message
  const received = {}; // name -> base64, from the frame scripts
  window.uvtrackGlb = function (name, b64) {
    received[name] = b64;
  };
  const gltfLoader = new THREE.GLTFLoader();

  function decode(b64) {
    const s = atob(b64);
    const u = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return u.buffer;
  }

  function load(i) {
    if (i < 0 || i >= frames.length) return Promise.resolve(null);
    if (loads[i]) return loads[i];
    const f = frames[i];
    loads[i] = new Promise((resolve, reject) => {
      if (!f.script) {
        reject(new Error(f.note || 'no 3D data'));
        return;
      }
      const s = document.createElement('script');
      s.src = f.script;
      s.onload = () => {
        const b64 = received[f.name];
        delete received[f.name];
        if (!b64) {
          reject(new Error(f.script + ' held no mesh'));
          return;
        }
        gltfLoader.parse(decode(b64), '', resolve, (e) => reject(e instanceof Error ? e : new Error(String(e))));
      };
      s.onerror = () => reject(new Error('cannot read ' + f.script));
      document.head.appendChild(s);
    })
      .then((gltf) => {
        loaded[i] = prepare(f, gltf);
        return loaded[i];
      })
      .catch((e) => {
        failed[i] = e.message;
        // a frame the run could not write is said in the report; anything else is a fault
        if (f.script) console.error('uvtrack 3D view: ' + f.name + ': ' + e.message);
        return null;
      })
      .then((r) => {
        views.forEach((v) => {
          if (frameOf(v) === i) request(v);
        });
        return r;
      });
    return loads[i];
  }

  function prepare(f, gltf) {
    const reg = gltf.scene.getObjectByName('registered');
    const scan = gltf.scene.getObjectByName('scan') || null;
    if (!reg || !reg.isMesh) throw new Error('the glb has no registered mesh');
    const group = new THREE.Group();
    const g = reg.geometry;
    // COLOR_0, COLOR_1 hold what the frame says, in this order
    const colours = {};
    const names = ['color', 'color_1'];
    let k = 0;
    if (f.confidence) colours.confidence = g.getAttribute(names[k++]);
    if (f.error) colours.error = g.getAttribute(names[k++]);
    g.deleteAttribute('color_1');
    g.computeVertexNormals();
    reg.userData.colours = colours;
    group.add(reg);
    if (scan && scan.isMesh) {
      scan.geometry.computeVertexNormals();
      group.add(scan);
    }
    // glTF's convention: +y up, the front faces +z (the view turns from there)
    const front = new THREE.Vector3(0, 0, 1);
    const up = new THREE.Vector3(0, 1, 0);
    // the camera looks along −front: its right is (−front) × up
    const right = new THREE.Vector3().crossVectors(front.clone().negate(), up);
    // the registered mesh's box in the camera's axes
    const p = g.getAttribute('position');
    const axes = [right, up, front];
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    const q = new THREE.Vector3();
    for (let v = 0; v < p.count; v++) {
      q.fromBufferAttribute(p, v);
      for (let k = 0; k < 3; k++) {
        const d = q.dot(axes[k]);
        lo[k] = Math.min(lo[k], d);
        hi[k] = Math.max(hi[k], d);
      }
    }
    const extent = [0, 1, 2].map((k) => hi[k] - lo[k]);
    const centre = new THREE.Vector3();
    for (let k = 0; k < 3; k++) centre.addScaledVector(axes[k], (lo[k] + hi[k]) / 2);
    scene.add(group);
    group.visible = false;
    return {
      group, reg, scan, front, up, centre, extent,
      beside: right.clone().multiplyScalar(extent[0] * 1.1),
    };
  }

  // ---- views
  const views = [];
  const maxSize = [1, 1];
  document.querySelectorAll('canvas.v3d').forEach((canvas) => {
    const fixed = canvas.dataset.frameIndex === 'player' ? null : Number(canvas.dataset.frameIndex);
    const w = canvas.width, h = canvas.height;
    canvas.style.width = w + 'px';
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    maxSize[0] = Math.max(maxSize[0], canvas.width);
    maxSize[1] = Math.max(maxSize[1], canvas.height);
    const camera = new THREE.PerspectiveCamera(30, w / h, 0.1, 1000);
    const controls = new THREE.OrbitControls(camera, canvas);
    const view = {
      canvas, fixed, camera, controls, ctx: canvas.getContext('2d'),
      framed: false, dirty: true, onScreen: false, drawn: false, renders: 0,
    };
    controls.addEventListener('change', () => request(view));
    canvas.dataset.state = 'waiting';
    views.push(view);
  });
  renderer.setSize(maxSize[0], maxSize[1], false);

  const frameOf = (v) => (v.fixed === null ? current : v.fixed);

  // the camera in front of the mesh (and the scan beside it), the whole in sight
  function frameCamera(v, f) {
    const centre = f.centre.clone();
    let width = f.extent[0];
    if (ui.scan.value === 'beside' && f.scan) {
      centre.addScaledVector(f.beside, 0.5);
      width += f.beside.length();
    }
    const tan = Math.tan((v.camera.fov * Math.PI) / 360);
    const aspect = v.canvas.width / v.canvas.height;
    const dist = 1.08 * Math.max(f.extent[1] / 2 / tan, width / 2 / (tan * aspect)) + f.extent[2] / 2;
    v.camera.near = dist / 100;
    v.camera.far = dist * 100;
    v.camera.up.copy(f.up);
    v.camera.position.copy(centre).addScaledVector(f.front, dist);
    v.controls.target.copy(centre);
    v.camera.aspect = aspect;
    v.camera.updateProjectionMatrix();
    v.controls.update();
    v.framed = true;
  }

  function message(v, m) {
    const { ctx, canvas } = v;
    ctx.fillStyle = '#2b2f36';
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = '#dddddd';
    ctx.font = Math.round(14 * dpr) + 'px sans-serif';
    ctx.fillText(m, 12 * dpr, 24 * dpr);
  }

  function draw(v) {
    const i = frameOf(v);
    const f = loaded[i];
    if (!f) {
      if (failed[i] !== undefined) {
        message(v, frames[i].name + ': ' + failed[i]);
        v.canvas.dataset.state = 'failed';
      } else {
        if (!v.drawn) message(v, 'loading ' + frames[i].name + ' …');
        load(i);
      }
      return;
    }
    if (!v.framed) frameCamera(v, f);
    const mode = ui.colour.value;
    const scanMode = ui.scan.value;
    loaded.forEach((o) => {
      if (o) o.group.visible = o === f;
    });
    f.reg.visible = ui.showReg.checked;
    const col = f.reg.userData.colours[mode];
    if (col) {
      f.reg.geometry.setAttribute('color', col);
      f.reg.material = mats.coloured;
    } else {
      f.reg.material = mats.plain;
    }
    if (f.scan) {
      f.scan.visible = scanMode !== 'off';
      f.scan.material = scanMode === 'overlay' ? mats.scanGlass : mats.scan;
      f.scan.position.set(0, 0, 0);
      if (scanMode === 'beside') f.scan.position.copy(f.beside);
      f.scan.updateMatrixWorld();
    }
    const w = v.canvas.width, h = v.canvas.height;
    v.camera.aspect = w / h;
    v.camera.updateProjectionMatrix();
    sun.position.copy(v.camera.position);
    sun.target.position.copy(v.controls.target);
    sun.target.updateMatrixWorld();
    renderer.setViewport(0, 0, w, h);
    renderer.setScissor(0, 0, w, h);
    renderer.setScissorTest(true);
    renderer.render(scene, v.camera);
    v.ctx.drawImage(renderer.domElement, 0, maxSize[1] - h, w, h, 0, 0, w, h);
    v.drawn = true;
    v.renders++;
    v.canvas.dataset.frame = frames[i].name;
    v.canvas.dataset.renders = String(v.renders);
    v.canvas.dataset.state = 'rendered';
  }

  let scheduled = false;
  function request(v) {
    v.dirty = true;
    if (scheduled) return;
    scheduled = true;
    requestAnimationFrame(() => {
      scheduled = false;
      views.forEach((x) => {
        if (x.dirty && x.onScreen) {
          x.dirty = false;
          try {
            draw(x);
          } catch (e) {
            console.error('uvtrack 3D view: ' + e.message);
            x.canvas.dataset.state = 'failed';
          }
        }
      });
    });
  }
  const requestAll = () => views.forEach(request);

  const seen = new IntersectionObserver((entries) => {
    entries.forEach((e) => {
      const v = views.find((x) => x.canvas === e.target);
      v.onScreen = e.isIntersecting;
      if (v.onScreen && v.dirty) request(v);
    });
  });
  views.forEach((v) => seen.observe(v.canvas));

  // ---- the player
  function setFrame(i) {
    current = Math.max(0, Math.min(frames.length - 1, i));
    ui.slider.value = String(current);
    ui.name.textContent = frames[current].name;
    ui.index.textContent = String(current + 1);
    say(frames[current].note || '');
    views.forEach((v) => {
      if (v.fixed === null) request(v);
    });
    load(current);
    load(current + 1);
  }
  ui.slider.addEventListener('input', () => setFrame(Number(ui.slider.value)));
  let timer = null;
  ui.play.addEventListener('click', () => {
    if (timer !== null) {
      clearInterval(timer);
      timer = null;
      ui.play.textContent = '▶ play';
      return;
    }
    ui.play.textContent = '❚❚ pause';
    timer = setInterval(() => setFrame((current + 1) % frames.length), 700);
  });
  [ui.showReg, ui.colour].forEach((e) => e.addEventListener('change', requestAll));
  const reframe = () => {
    views.forEach((v) => {
      v.framed = false;
    });
    requestAll();
  };
  ui.scan.addEventListener('change', reframe);
  ui.reset.addEventListener('click', reframe);

  setFrame(0);
  body.dataset.v3d = 'ready';
})();
