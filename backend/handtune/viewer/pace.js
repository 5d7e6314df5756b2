// The 3D hand's pace on a computer that draws WebGL in software (issue 18 §3). The viewer proxy
// puts this into viser's page (handtune.viewer.pace_script, api/routes/viewer_proxy.py).
//
// Why: without a graphics card the browser composites in software, so every WebGL frame of
// the hand is read back to the CPU on the page's main thread — the same thread that handles a
// typed threshold and draws the traces (measured: 30–80 ms a frame, back to back, since the
// hand moves at 30 Hz). Here, and only here, the viewer draws at most SOFTWARE_FPS frames a
// second and without multisampling; with a graphics card nothing changes.
//
// Inlined first in viser's <head>: it must run before viser's script creates its canvas.
(() => {
  const SOFTWARE_FPS = 12;
  const SOFTWARE = /swiftshader|llvmpipe|softpipe|software|basic render/i;

  let renderer = "";
  try {
    const probe = document.createElement("canvas");
    const gl = probe.getContext("webgl2") || probe.getContext("webgl");
    if (gl) {
      const info = gl.getExtension("WEBGL_debug_renderer_info");
      renderer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
      const lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
    }
  } catch {
    /* no WebGL at all: viser says so itself */
  }
  const software = SOFTWARE.test(renderer);
  // For tests and the curious: what was detected, the pace and the frames drawn.
  const pace = { renderer, software, fps: software ? SOFTWARE_FPS : null, frames: 0 };
  window.handtuneViewerPace = pace;
  if (!software) return;

  // No multisampling: in software it multiplies the cost of every pixel.
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, attributes) {
    if (type === "webgl2" || type === "webgl") attributes = { ...attributes, antialias: false };
    return getContext.call(this, type, attributes);
  };

  // At most SOFTWARE_FPS animation frames a second: a frame asked for sooner waits its turn.
  const interval = 1000 / SOFTWARE_FPS;
  const nativeRequest = window.requestAnimationFrame.bind(window);
  const nativeCancel = window.cancelAnimationFrame.bind(window);
  const waiting = new Map(); // our id -> { timer, frame }
  let lastFrame = -Infinity;
  let nextId = 0;
  window.requestAnimationFrame = (callback) => {
    const id = ++nextId;
    const entry = { timer: null, frame: null };
    const ask = () => {
      entry.timer = null;
      entry.frame = nativeRequest((time) => {
        waiting.delete(id);
        if (time - lastFrame >= interval * 0.5) {
          lastFrame = time;
          pace.frames += 1;
        }
        callback(time);
      });
    };
    waiting.set(id, entry);
    const wait = lastFrame + interval - performance.now();
    if (wait > 1) entry.timer = setTimeout(ask, wait);
    else ask();
    return id;
  };
  window.cancelAnimationFrame = (id) => {
    const entry = waiting.get(id);
    if (!entry) return;
    waiting.delete(id);
    if (entry.timer !== null) clearTimeout(entry.timer);
    if (entry.frame !== null) nativeCancel(entry.frame);
  };
})();
