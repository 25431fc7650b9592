// An independent facial-expression classifier for `morpheus eval expressions`: face-api's
// expression network (@vladmandic/face-api, MIT; weights inside the npm package, trained on
// human faces) behind its own SSD MobileNet face detector, on TensorFlow.js's WebAssembly
// backend (the .wasm ships in @tensorflow/tfjs-backend-wasm): nothing is downloaded at run time.
//
//   node read-expressions.cjs FRAMES.rgb WIDTH HEIGHT
//
// FRAMES.rgb holds N frames of WIDTH x HEIGHT x 3 RGB bytes back to back. Prints one JSON line
// per frame: {"face": false} or {"face": true, "score": s, "box": [x, y, w, h],
// "expressions": {"neutral": p, "happy": p, "sad": p, "angry": p, "fearful": p, "disgusted": p,
// "surprised": p}}; a last line {"done": N, "ms_per_frame": t}.
const fs = require("node:fs");
const path = require("node:path");
const faceapi = require("@vladmandic/face-api/dist/face-api.node-wasm.js");

const MODELS = path.join(path.dirname(require.resolve("@vladmandic/face-api/package.json")), "model");

async function main() {
  const [file, w, h] = [process.argv[2], Number(process.argv[3]), Number(process.argv[4])];
  if (!file || !(w > 0) || !(h > 0)) {
    console.error("usage: node read-expressions.cjs FRAMES.rgb WIDTH HEIGHT");
    process.exit(2);
  }
  const tf = faceapi.tf;
  await tf.setBackend("wasm");
  await tf.ready();
  await faceapi.nets.ssdMobilenetv1.loadFromDisk(MODELS);
  await faceapi.nets.faceExpressionNet.loadFromDisk(MODELS);
  const options = new faceapi.SsdMobilenetv1Options({ minConfidence: 0.3, maxResults: 1 });
  const bytes = fs.readFileSync(file);
  const size = w * h * 3;
  if (bytes.length % size) {
    console.error(`${file}: ${bytes.length} bytes is not a whole number of ${w}x${h} RGB frames`);
    process.exit(2);
  }
  const n = bytes.length / size;
  const t0 = Date.now();
  for (let k = 0; k < n; k++) {
    const frame = tf.tensor3d(new Uint8Array(bytes.buffer, bytes.byteOffset + k * size, size), [h, w, 3], "int32");
    const found = await faceapi.detectSingleFace(frame, options).withFaceExpressions();
    frame.dispose();
    if (!found) {
      console.log(JSON.stringify({ face: false }));
      continue;
    }
    const b = found.detection.box;
    const expressions = {};
    for (const [k2, v] of Object.entries(found.expressions)) expressions[k2] = Math.round(v * 1e4) / 1e4;
    console.log(JSON.stringify({ face: true, score: Math.round(found.detection.score * 1e3) / 1e3,
      box: [b.x, b.y, b.width, b.height].map(Math.round), expressions }));
  }
  console.log(JSON.stringify({ done: n, ms_per_frame: n ? (Date.now() - t0) / n : 0 }));
}

main().catch((e) => { console.error(e.stack || String(e)); process.exit(1); });
