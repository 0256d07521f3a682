// Line segments drawn in one object: the bones of a skeleton (or of several), replaced in one message.
import { THREE } from "nicegui-scene";

export default class Segments {
  mesh;

  create_mesh(positions) {
    const geometry = new THREE.BufferGeometry();
    const material = new THREE.LineBasicMaterial({ transparent: true });
    this.mesh = new THREE.LineSegments(geometry, material);
    this.set_segments(positions);
    return this.mesh;
  }

  // positions: flat [x0, y0, z0, x1, y1, z1, ...], two points per segment
  set_segments(positions) {
    this.mesh.geometry.setAttribute("position", new THREE.Float32BufferAttribute(positions, 3));
    this.mesh.geometry.computeBoundingSphere();
  }
}
