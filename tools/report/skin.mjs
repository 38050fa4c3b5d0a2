// The viewer's skinning outside the browser, for comparison with the body crate's forward pass
// (tests/report.rs): decodes one frame of a report's sequence file as the page does, writes
// the SMPL-X parameters the page plays (params.json, for `mogras body-pose`), the vertices
// the page draws (vertices.f32, little-endian V x 3) and its posed joints (joints.f32, J x 3).
//
//   node skin.mjs REPORT_DIR ROW FRAME OUT_DIR
import fs from 'node:fs';
import path from 'node:path';
import { unpack } from './src/data.js';
import { Skinner, decodePose } from './src/viewer.js';

const [dir, row, frameArg, out] = process.argv.slice(2);
const data = (file) => {
  let payload;
  new Function('MOGRAS', fs.readFileSync(path.join(dir, 'data', file), 'utf8'))({ data: (_, p) => { payload = p; } });
  return payload;
};
const b = data('body.js');
const [template, faces, shapedirs, jshape, offsets, joints, weights] = await Promise.all(
  [b.template, b.faces, b.shapedirs, b.joint_shapedirs, b.skin_offsets, b.skin_joints, b.skin_weights].map(unpack));
const model = { ...b, template, faces, shapedirs, jshape, offsets, sjoints: joints, sweights: weights };
const m = data(`seq/${row}.js`).motion;
const pose = decodePose(await unpack(m.pose), m.pose_step);
const transl = await unpack(m.transl);
const f = Number(frameArg);
const sk = new Skinner(model, m.betas, pose, transl, m.frames);
const v = sk.skin(f, new Float32Array(model.vertices * 3));
const p = Array.from(pose.slice(f * 165, f * 165 + 165));
fs.mkdirSync(out, { recursive: true });
fs.writeFileSync(path.join(out, 'params.json'), JSON.stringify({
  betas: m.betas.slice(0, model.betas), global_orient: p.slice(0, 3), body_pose: p.slice(3, 66), jaw_pose: p.slice(66, 69),
  leye_pose: p.slice(69, 72), reye_pose: p.slice(72, 75), left_hand_pose: p.slice(75, 120), right_hand_pose: p.slice(120, 165),
  transl: Array.from(transl.slice(3 * f, 3 * f + 3)),
}));
fs.writeFileSync(path.join(out, 'vertices.f32'), Buffer.from(v.buffer));
// The posed joints: the translations of the joints' world transforms.
const G = sk.G, J = new Float32Array(model.joints * 3);
for (let j = 0; j < model.joints; j++) for (let c = 0; c < 3; c++) J[3 * j + c] = G[12 * j + 4 * c + 3] + transl[3 * f + c];
fs.writeFileSync(path.join(out, 'joints.f32'), Buffer.from(J.buffer));
console.log(JSON.stringify({ vertices: model.vertices, frame: f, frames: m.frames }));
