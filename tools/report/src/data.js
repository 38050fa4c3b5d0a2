// Data files are scripts calling MOGRAS.data(name, payload): a page opened from file:// may
// load scripts from its folder but may not fetch() files.
const pending = new Map();
const store = new Map();
let onRun = null;

export function install(runHandler) {
  onRun = runHandler;
  window.MOGRAS = window.MOGRAS || {};
  window.MOGRAS.data = (name, payload) => {
    store.set(name, payload);
    const p = pending.get(name);
    if (p) {
      pending.delete(name);
      p.resolve(payload);
    } else if (name === 'run' && onRun) {
      onRun(payload);
    }
  };
}

export function load(name) {
  if (store.has(name)) return Promise.resolve(store.get(name));
  if (pending.has(name)) return pending.get(name).promise;
  let entry;
  const promise = new Promise((resolve, reject) => { entry = { resolve, reject }; });
  entry.promise = promise;
  pending.set(name, entry);
  const s = document.createElement('script');
  s.src = 'data/' + name + '.js';
  s.onerror = () => {
    pending.delete(name);
    entry.reject(new Error('cannot load data/' + name + '.js'));
  };
  document.head.appendChild(s);
  return promise;
}

/** A packed array: base64 of zlib bytes, inflated by the browser. */
export async function unpack(p) {
  const s = atob(p.z);
  const bin = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) bin[i] = s.charCodeAt(i);
  const stream = new Blob([bin]).stream().pipeThrough(new DecompressionStream('deflate'));
  const buf = await new Response(stream).arrayBuffer();
  switch (p.t) {
    case 'f32': return new Float32Array(buf);
    case 'u32': return new Uint32Array(buf);
    case 'u16': return new Uint16Array(buf);
    case 'i16': return new Int16Array(buf);
    default: return new Uint8Array(buf);
  }
}
