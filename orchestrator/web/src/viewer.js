// The 3D viewer: a skin sequence (physeme.web.sequence) played on a three.js mesh, its
// activation curves under it with a playhead, play/pause and a scrub bar.
//
// The skin is coloured by each vertex's displacement from frame 0 (white → red at the
// sequence's largest displacement), so small motions stay visible.

import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { getArrayBuffer, getJson } from './api.js';
import { linePlot } from './plot.js';

const $ = (id) => document.getElementById(id);

export class Viewer {
  constructor({ onError }) {
    this.onError = onError;
    this.sequence = null;
    this.frame = 0;
    this.playing = false;
    this.time = 0;
    this.renders = 0;
    this.started = false;
  }

  async show() {
    if (!this.started) {
      this.started = true;
      this.setUp();
    }
    await this.refreshList();
  }

  setUp() {
    const canvas = $('viewer-canvas');
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color('#f4f5f7');
    this.camera = new THREE.PerspectiveCamera(30, 1, 0.001, 100);
    this.scene.add(new THREE.HemisphereLight('#ffffff', '#8d8d99', 1.6));
    this.light = new THREE.DirectionalLight('#ffffff', 1.8);
    this.scene.add(this.light);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener('change', () => this.render());
    window.addEventListener('resize', () => this.resize());
    $('viewer-play').addEventListener('click', () => this.toggle());
    $('viewer-scrub').addEventListener('input', (event) => {
      this.pause();
      this.seek(Number(event.target.value));
    });
    $('viewer-select').addEventListener('change', (event) => this.load(event.target.value));
    this.resize();
  }

  resize() {
    const canvas = this.renderer.domElement;
    const width = canvas.clientWidth || 640;
    const height = canvas.clientHeight || 420;
    this.renderer.setSize(width, height, false);
    this.camera.aspect = width / height;
    this.camera.updateProjectionMatrix();
    this.render();
    if (this.sequence) this.drawCurves();
  }

  async refreshList() {
    try {
      const page = await getJson('/v1/dashboard/sequences');
      const select = $('viewer-select');
      const current = select.value;
      select.replaceChildren(
        ...page.items.map((item) => {
          const option = document.createElement('option');
          option.value = item.id;
          option.textContent = `${item.name} — ${item.frame_count} frames, ${item.duration_s.toFixed(2)} s`;
          return option;
        }),
      );
      $('viewer-empty').hidden = page.items.length > 0;
      $('viewer-problems').textContent = page.problems.join('\n');
      if (page.items.length && !this.sequence) await this.load(page.items[0].id);
      else if (current) select.value = current;
    } catch (error) {
      this.onError(error);
    }
  }

  async load(id) {
    const root = $('viewer');
    root.dataset.ready = 'false';
    this.pause();
    try {
      const manifest = await getJson(`/v1/dashboard/sequence?id=${encodeURIComponent(id)}`);
      const [triangles, positions, activations] = await Promise.all([
        getArrayBuffer(manifest.files.triangles),
        getArrayBuffer(manifest.files.positions),
        getArrayBuffer(manifest.files.activations),
      ]);
      this.sequence = {
        manifest,
        triangles: new Uint32Array(triangles),
        positions: new Float32Array(positions),
        activations: new Float32Array(activations),
      };
    } catch (error) {
      this.onError(error);
      return;
    }
    $('viewer-select').value = id;
    this.buildMesh();
    this.drawCurves();
    const scrub = $('viewer-scrub');
    scrub.max = String(this.sequence.manifest.frame_count - 1);
    this.time = 0;
    this.seek(0);
    root.dataset.ready = 'true';
    root.dataset.frameCount = String(this.sequence.manifest.frame_count);
  }

  buildMesh() {
    const { manifest, triangles, positions } = this.sequence;
    const V = manifest.vertex_count;
    if (this.mesh) {
      this.scene.remove(this.mesh);
      this.mesh.geometry.dispose();
    }
    const geometry = new THREE.BufferGeometry();
    const position = new THREE.BufferAttribute(positions.slice(0, V * 3), 3);
    position.setUsage(THREE.DynamicDrawUsage);
    geometry.setAttribute('position', position);
    const color = new THREE.BufferAttribute(new Float32Array(V * 3).fill(1), 3);
    color.setUsage(THREE.DynamicDrawUsage);
    geometry.setAttribute('color', color);
    geometry.setIndex(new THREE.BufferAttribute(triangles, 1));
    geometry.computeVertexNormals();
    geometry.computeBoundingSphere();
    const material = new THREE.MeshStandardMaterial({
      vertexColors: true,
      roughness: 0.7,
      metalness: 0.0,
      side: THREE.DoubleSide,
      color: '#f1c8b0',
    });
    this.mesh = new THREE.Mesh(geometry, material);
    this.scene.add(this.mesh);

    // Largest displacement from frame 0 over the sequence (for the colour scale).
    let largest = 0;
    for (let f = 1; f < manifest.frame_count; f += 1) {
      const offset = f * V * 3;
      for (let i = 0; i < V * 3; i += 3) {
        const dx = positions[offset + i] - positions[i];
        const dy = positions[offset + i + 1] - positions[i + 1];
        const dz = positions[offset + i + 2] - positions[i + 2];
        largest = Math.max(largest, dx * dx + dy * dy + dz * dz);
      }
    }
    this.largestDisplacement = Math.sqrt(largest);
    $('viewer-scale').textContent =
      `colour: displacement from frame 0, white 0 → red ${(this.largestDisplacement * 1e3).toFixed(2)} mm`;

    const sphere = geometry.boundingSphere;
    const up = new THREE.Vector3(...manifest.up);
    const front = new THREE.Vector3(...manifest.front);
    this.camera.up.copy(up);
    this.camera.near = sphere.radius / 100;
    this.camera.far = sphere.radius * 100;
    const distance = sphere.radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2)) * 1.1;
    this.camera.position.copy(sphere.center).addScaledVector(front, distance).addScaledVector(up, sphere.radius * 0.25);
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(sphere.center);
    this.controls.update();
    this.light.position.copy(sphere.center).addScaledVector(front, distance).addScaledVector(up, distance);
  }

  seek(frame) {
    const { manifest, positions } = this.sequence;
    const V = manifest.vertex_count;
    this.frame = Math.max(0, Math.min(manifest.frame_count - 1, Math.round(frame)));
    const geometry = this.mesh.geometry;
    const position = geometry.getAttribute('position');
    const offset = this.frame * V * 3;
    position.array.set(positions.subarray(offset, offset + V * 3));
    position.needsUpdate = true;
    const color = geometry.getAttribute('color');
    const scale = this.largestDisplacement > 0 ? 1 / this.largestDisplacement : 0;
    for (let i = 0; i < V * 3; i += 3) {
      const dx = positions[offset + i] - positions[i];
      const dy = positions[offset + i + 1] - positions[i + 1];
      const dz = positions[offset + i + 2] - positions[i + 2];
      const s = Math.min(1, Math.sqrt(dx * dx + dy * dy + dz * dz) * scale);
      color.array[i] = 1;
      color.array[i + 1] = 1 - 0.8 * s;
      color.array[i + 2] = 1 - 0.8 * s;
    }
    color.needsUpdate = true;
    geometry.computeVertexNormals();
    $('viewer-scrub').value = String(this.frame);
    const seconds = this.frame / manifest.rate_hz;
    const phone = manifest.phones.find((p) => p.start_s <= seconds && seconds < p.end_s);
    $('viewer-time').textContent =
      `frame ${this.frame + 1} / ${manifest.frame_count} · ${seconds.toFixed(3)} s` +
      (phone ? ` · /${phone.label}/` : '');
    $('viewer').dataset.frame = String(this.frame);
    this.drawCurves();
    this.render();
  }

  drawCurves() {
    const { manifest, activations } = this.sequence;
    const M = manifest.muscles.length;
    const F = manifest.frame_count;
    const times = Array.from({ length: F }, (_, f) => f / manifest.rate_hz);
    // The most active muscles only (a full face has dozens; ten lines stay readable).
    // A muscle with a resting tone may relax below it (a negative activation): the
    // peak is the largest |activation| and the axis reaches down to the lowest.
    let lowest = 0;
    const peaks = manifest.muscles.map((name, m) => {
      let peak = 0;
      for (let f = 0; f < F; f += 1) {
        const a = activations[f * M + m];
        peak = Math.max(peak, Math.abs(a));
        lowest = Math.min(lowest, a);
      }
      return { name, m, peak };
    });
    peaks.sort((a, b) => b.peak - a.peak);
    const series = peaks.slice(0, 10).map(({ name, m }) => ({
      x: times,
      y: times.map((_, f) => activations[f * M + m]),
      label: name,
    }));
    const canvas = $('viewer-curves');
    const points = linePlot(canvas, {
      series,
      xLabel: 'time (s)',
      yLabel: 'activation',
      xRange: [0, Math.max(times[F - 1], 1 / manifest.rate_hz)],
      yRange: [lowest * 1.05, Math.max(0.05, ...peaks.map((p) => p.peak)) * 1.05],
      spans: manifest.phones.map((p) => ({ start: p.start_s, end: p.end_s, label: p.label })),
      playhead: this.frame / manifest.rate_hz,
    });
    canvas.dataset.points = String(points);
  }

  render() {
    if (!this.renderer) return;
    this.renderer.render(this.scene, this.camera);
    this.renders += 1;
    $('viewer').dataset.renders = String(this.renders);
  }

  toggle() {
    if (this.playing) this.pause();
    else this.play();
  }

  play() {
    if (!this.sequence) return;
    const { manifest } = this.sequence;
    if (this.frame >= manifest.frame_count - 1) this.frame = 0;
    this.time = this.frame / manifest.rate_hz;
    this.playing = true;
    $('viewer-play').textContent = 'Pause';
    $('viewer').dataset.playing = 'true';
    let last = performance.now();
    const step = (now) => {
      if (!this.playing) return;
      this.time += (now - last) / 1000;
      last = now;
      const frame = Math.floor(this.time * manifest.rate_hz);
      if (frame >= manifest.frame_count) {
        this.time = 0; // loop
      }
      const wrapped = frame % manifest.frame_count;
      if (wrapped !== this.frame) this.seek(wrapped);
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  }

  pause() {
    this.playing = false;
    $('viewer-play').textContent = 'Play';
    $('viewer').dataset.playing = 'false';
  }
}
