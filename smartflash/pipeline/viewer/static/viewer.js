/* Smart Flash viewer: relight, zoom and measure a photometric-stereo result in the browser,
 * from file://.
 *
 * Everything comes from data.js (window.SMARTFLASH_VIEWER, written by smartflash): the maps
 * as data URIs, whose pixels a file:// page may read (sibling image files it may not), at
 * the overview's size; a larger result also has full-resolution tiles (tiles/rRcC.js, two
 * data-URI JPEGs each: normals (n + 1) / 2 and albedo), loaded with <script src> as one zooms
 * in past the overview's resolution.
 *
 * Drawing is two steps, the same in WebGL and in the 2D-canvas fallback (used where WebGL is
 * missing, or forced with ?renderer=2d): the visible part of the result is resampled to the
 * screen's pixels (normal and albedo, the overview under the finest tiles loaded: nearest
 * pixel when magnified), then each screen pixel is shaded by the mode:
 *   Lambertian          linear albedo x max(0, n . l)
 *   Specular            + ks x max(0, n . h)^shininess (Blinn-Phong, h halfway between the
 *                       light and the viewer, +z)
 *   Specular enhancement  kd x albedo x max(0, n . l) + ks x max(0, n . h)^shininess: the
 *                       colour turned down so the highlight shows the shape (Malzbender et
 *                       al. 2001, as in RTIViewer)
 *   Normal unsharp masking  Lambertian with n' = normalize(n + gain x (n - blur(n))), blur a
 *                       Gaussian of `radius` screen pixels: fine relief stands out
 * then the sRGB curve (IEC 61966-2-1). Directions are in the photometric frame: x right, y up,
 * z toward the camera. Dragging on the picture puts the light above the pointer (the light
 * tool), pans (the hand tool, Shift or the middle button) or draws a measuring line; the
 * wheel and a pinch zoom. The view (light, mode, zoom, centre) is kept in the URL's hash.
 * window.smartflashViewer exposes the state for tests.
 */
(function () {
  "use strict";

  var D = window.SMARTFLASH_VIEWER;
  var params = new URLSearchParams(window.location.search);
  var state = { light: [0, 0, 1], mode: "lambert", specular: 0.5, shininess: 40, diffuse: 0.3,
                gain: 3, radius: 8, renderer: null, ready: false, view: "relight", frames: 0,
                error: null, zoom: 1, centre: [0, 0], tool: "light", loading: 0,
                tilesShown: 0, measure: null, snapshot: null };
  window.smartflashViewer = state;
  var MODES = { lambert: 0, specular: 1, enhance: 2, unsharp: 3, normal: 4, albedo: 5 };
  var MAX_ZOOM = 16;
  var PARALLEL_TILES = 4;

  function el(id) { return document.getElementById(id); }
  function add(parent, tag, content, cls) {
    var node = document.createElement(tag);
    if (content !== undefined && content !== null) { node.textContent = String(content); }
    if (cls) { node.className = cls; }
    parent.appendChild(node);
    return node;
  }
  function svg(parent, tag, attrs) {
    var node = document.createElementNS("http://www.w3.org/2000/svg", tag);
    Object.keys(attrs).forEach(function (k) { node.setAttribute(k, attrs[k]); });
    parent.appendChild(node);
    return node;
  }
  function fixed(v, digits) { return v === null || v === undefined ? "-" : Number(v).toFixed(digits); }
  function percent(v, digits) { return v === null || v === undefined ? "-" : (100 * v).toFixed(digits) + "\u00a0%"; }
  function clamp(v, lo, hi) { return v < lo ? lo : v > hi ? hi : v; }

  function loadImage(uri) {
    return new Promise(function (resolve, reject) {
      var img = new Image();
      img.onload = function () { resolve(img); };
      img.onerror = function () { reject(new Error("a picture in data.js could not be decoded")); };
      img.src = uri;
    });
  }

  function pixelsOf(image, w, h) {
    var scratch = document.createElement("canvas");
    scratch.width = w;
    scratch.height = h;
    var ctx = scratch.getContext("2d");
    ctx.drawImage(image, 0, 0, w, h);
    return ctx.getImageData(0, 0, w, h).data;
  }

  var LINEAR = new Float32Array(256);
  (function () {
    for (var c = 0; c < 256; c++) {
      var v = c / 255;
      LINEAR[c] = v <= 0.04045 ? v / 12.92 : Math.pow((v + 0.055) / 1.055, 2.4);
    }
  })();

  // --- the result's geometry: full-resolution pixels, the overview and the tiles ----------
  var W = D ? D.full_size[0] : 1, H = D ? D.full_size[1] : 1;
  var OW = D ? D.size[0] : 1, OH = D ? D.size[1] : 1;
  var TILES = D && D.tiles ? D.tiles : null;
  var tiles = {};          // "r,c" -> {row, col, x, y, w, h, ready, normal, albedo, np, ap}
  var queue = [];
  var active = 0;
  var overview = null;     // {normal, albedo} images; np/ap pixels once read
  var dpr = window.devicePixelRatio || 1;
  var css = { w: 1, h: 1 };  // the canvas's size in CSS pixels

  function fitZoom() { return Math.min(css.w / W, css.h / H); }
  function toCss(ix, iy) {
    return [(ix - state.centre[0]) * state.zoom + css.w / 2, (iy - state.centre[1]) * state.zoom + css.h / 2];
  }
  function toImage(x, y) {
    return [state.centre[0] + (x - css.w / 2) / state.zoom, state.centre[1] + (y - css.h / 2) / state.zoom];
  }
  state.css = function () { return [css.w, css.h]; };
  state.toClient = function (ix, iy) {   // for tests: where an image point is on the page
    var r = el("relight").getBoundingClientRect(), p = toCss(ix, iy);
    return [r.left + p[0], r.top + p[1]];
  };
  function useTiles() { return !!TILES && state.zoom * dpr * (W / OW) > 1.01; }

  function visibleTiles() {
    if (!TILES) { return []; }
    var a = toImage(0, 0), b = toImage(css.w, css.h), s = TILES.size, out = [];
    var c0 = clamp(Math.floor(a[0] / s), 0, TILES.cols - 1), c1 = clamp(Math.floor((b[0] - 1e-6) / s), 0, TILES.cols - 1);
    var r0 = clamp(Math.floor(a[1] / s), 0, TILES.rows - 1), r1 = clamp(Math.floor((b[1] - 1e-6) / s), 0, TILES.rows - 1);
    for (var r = r0; r <= r1; r++) {
      for (var c = c0; c <= c1; c++) { out.push([r, c]); }
    }
    return out;
  }

  function tile(r, c) {
    var key = r + "," + c;
    if (!tiles[key]) {
      var s = TILES.size;
      tiles[key] = { row: r, col: c, x: c * s, y: r * s, w: Math.min(s, W - c * s),
                     h: Math.min(s, H - r * s), ready: false, requested: false };
    }
    return tiles[key];
  }

  function requestTiles() {
    if (!useTiles()) { return; }
    visibleTiles().forEach(function (rc) {
      var t = tile(rc[0], rc[1]);
      if (!t.requested) { t.requested = true; queue.push(t); state.loading += 1; }
    });
    pump();
  }

  function pump() {
    while (active < PARALLEL_TILES && queue.length) {
      var t = queue.shift();
      active += 1;
      var script = document.createElement("script");
      script.src = TILES.folder + "/r" + t.row + "c" + t.col + ".js";
      script.onload = script.onerror = function (e) {
        var s = e.target;
        if (e.type === "error") {
          console.warn("viewer tile missing: " + s.src);
          finishTile();
        }
        s.parentNode.removeChild(s);
      };
      document.head.appendChild(script);
    }
  }
  function finishTile() { active -= 1; state.loading -= 1; pump(); }

  window.smartflashTile = function (row, col, normalUri, albedoUri) {
    var t = tile(row, col);
    Promise.all([loadImage(normalUri), loadImage(albedoUri)]).then(function (images) {
      t.normal = images[0];
      t.albedo = images[1];
      t.ready = true;
      if (state.renderer) { state.renderer.addTile(t); }
      finishTile();
      geometryChanged();
    }).catch(function (err) { console.warn(String(err)); finishTile(); });
  };

  function shownTiles() {
    if (!useTiles()) { return []; }
    return visibleTiles().map(function (rc) { return tile(rc[0], rc[1]); })
      .filter(function (t) { return t.ready; });
  }

  // --- WebGL ------------------------------------------------------------------------------
  var QUAD_VERTEX = [
    "attribute vec2 aPos;",
    "uniform vec4 uRect;",   // x0, y0, x1, y1 in clip coordinates
    "varying vec2 vUv;",
    "void main() {",
    "  vUv = aPos;",       // image row 0 at the top: uv (0, 0) is the top-left pixel
    "  gl_Position = vec4(mix(uRect.xy, uRect.zw, aPos), 0.0, 1.0);",
    "}"].join("\n");
  var GATHER = [   // one source (overview or tile) into the screen-sized normal or albedo buffer
    "precision highp float;",
    "uniform sampler2D uTex;",
    "uniform float uKind;",  // 0 overview normal (alpha = solved), 1 tile normal (JPEG), 2 albedo
    "varying vec2 vUv;",
    "void main() {",
    "  vec4 c = texture2D(uTex, vUv);",
    "  if (uKind < 0.5) { gl_FragColor = c.a < 0.5 ? vec4(0.0) : vec4(c.rgb, 1.0); return; }",
    "  if (uKind < 1.5) {",
    "    vec3 v = c.rgb * 2.0 - 1.0;",
    "    gl_FragColor = length(v) < 0.5 ? vec4(0.0) : vec4(normalize(v) * 0.5 + 0.5, 1.0);",
    "    return;",
    "  }",
    "  gl_FragColor = vec4(c.rgb, 1.0);",
    "}"].join("\n");
  var SHADE = [
    "precision highp float;",
    "uniform sampler2D uNormal;",
    "uniform sampler2D uAlbedo;",
    "uniform vec2 uSize;",
    "uniform vec3 uLight;",
    "uniform float uMode;",
    "uniform float uSpecular;",
    "uniform float uShininess;",
    "uniform float uDiffuse;",
    "uniform float uGain;",
    "uniform float uRadius;",
    "vec3 toLinear(vec3 c) {",
    "  return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), c));",
    "}",
    "vec3 toSrgb(vec3 c) {",
    "  c = clamp(c, 0.0, 1.0);",
    "  return mix(12.92 * c, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), c));",
    "}",
    "void main() {",
    "  vec2 uv = gl_FragCoord.xy / uSize;",
    "  vec4 coded = texture2D(uNormal, uv);",
    "  if (coded.a < 0.5) { gl_FragColor = vec4(0.0, 0.0, 0.0, 1.0); return; }",
    "  vec3 albedo = texture2D(uAlbedo, uv).rgb;",
    "  if (uMode > 4.5) { gl_FragColor = vec4(albedo, 1.0); return; }",
    "  if (uMode > 3.5) { gl_FragColor = vec4(coded.rgb, 1.0); return; }",
    "  vec3 n = normalize(coded.rgb * 2.0 - 1.0);",
    "  if (uMode > 2.5) {",   // unsharp masking: a 7 x 7 Gaussian of the solved normals
    "    vec4 sum = vec4(0.0);",
    "    for (int i = -3; i <= 3; i++) {",
    "      for (int j = -3; j <= 3; j++) {",
    "        vec2 d = vec2(float(i), float(j));",
    "        vec4 s = texture2D(uNormal, uv + d * (uRadius / 3.0) / uSize);",
    "        float w = exp(-dot(d, d) / 4.5) * s.a;",
    "        sum += vec4((s.rgb * 2.0 - 1.0) * w, w);",
    "      }",
    "    }",
    "    vec3 blur = sum.xyz / max(sum.w, 1e-6);",
    "    n = normalize(n + uGain * (n - blur));",
    "  }",
    "  float lambert = max(dot(n, uLight), 0.0);",
    "  vec3 h = normalize(uLight + vec3(0.0, 0.0, 1.0));",
    "  float lobe = lambert > 0.0 ? pow(max(dot(n, h), 0.0), uShininess) : 0.0;",
    "  vec3 a = toLinear(albedo);",
    "  vec3 colour = a * lambert;",
    "  if (uMode > 0.5 && uMode < 1.5) { colour += vec3(uSpecular * lobe); }",
    "  if (uMode > 1.5 && uMode < 2.5) { colour = uDiffuse * a * lambert + vec3(uSpecular * lobe); }",
    "  gl_FragColor = vec4(toSrgb(colour), 1.0);",
    "}"].join("\n");

  function compile(gl, type, source) {
    var shader = gl.createShader(type);
    gl.shaderSource(shader, source);
    gl.compileShader(shader);
    if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
      throw new Error("WebGL shader: " + gl.getShaderInfoLog(shader));
    }
    return shader;
  }

  function program(gl, fragment) {
    var p = gl.createProgram();
    gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, QUAD_VERTEX));
    gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, fragment));
    gl.bindAttribLocation(p, 0, "aPos");
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) {
      throw new Error("WebGL program: " + gl.getProgramInfoLog(p));
    }
    return p;
  }

  function texture(gl, image, minify) {
    var tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.pixelStorei(gl.UNPACK_COLORSPACE_CONVERSION_WEBGL, gl.NONE);
    gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, false);
    gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, image);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, minify || gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    return tex;
  }

  function webglRenderer(canvas) {
    var gl = canvas.getContext("webgl", { antialias: false, alpha: false,
                                          preserveDrawingBuffer: true });
    if (!gl) { return null; }
    var gather = program(gl, GATHER), shade = program(gl, SHADE);
    var buffer = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([0, 0, 1, 0, 0, 1, 1, 1]), gl.STATIC_DRAW);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    var over = { normal: texture(gl, overview.normal), albedo: texture(gl, overview.albedo) };
    var u = {};
    ["uRect", "uTex", "uKind"].forEach(function (n) { u["g" + n] = gl.getUniformLocation(gather, n); });
    ["uRect", "uNormal", "uAlbedo", "uSize", "uLight", "uMode", "uSpecular", "uShininess",
     "uDiffuse", "uGain", "uRadius"].forEach(function (n) { u[n] = gl.getUniformLocation(shade, n); });
    var targets = null, size = [0, 0];

    function target(w, h) {
      var tex = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, tex);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, w, h, 0, gl.RGBA, gl.UNSIGNED_BYTE, null);
      [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER].forEach(function (p) { gl.texParameteri(gl.TEXTURE_2D, p, gl.NEAREST); });
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
      var fb = gl.createFramebuffer();
      gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, tex, 0);
      return { tex: tex, fb: fb };
    }

    function clipRect(x, y, w, h) {   // an image rectangle -> clip coordinates
      var a = toCss(x, y), b = toCss(x + w, y + h);
      return [2 * a[0] / css.w - 1, 1 - 2 * a[1] / css.h, 2 * b[0] / css.w - 1, 1 - 2 * b[1] / css.h];
    }

    function draw(tex, rect, kind) {
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, tex);
      gl.uniform4f(u.guRect, rect[0], rect[1], rect[2], rect[3]);
      gl.uniform1f(u.guKind, kind);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }

    return {
      name: "webgl",
      addTile: function (t) {
        t.gl = { normal: texture(gl, t.normal, gl.LINEAR), albedo: texture(gl, t.albedo, gl.LINEAR) };
      },
      gather: function () {
        var w = canvas.width, h = canvas.height;
        if (!targets || size[0] !== w || size[1] !== h) {
          targets = [target(w, h), target(w, h)];
          size = [w, h];
        }
        var shown = shownTiles();
        state.tilesShown = shown.length;
        gl.useProgram(gather);
        gl.uniform1i(u.guTex, 0);
        gl.viewport(0, 0, w, h);
        var whole = clipRect(0, 0, W, H);
        [0, 1].forEach(function (k) {
          gl.bindFramebuffer(gl.FRAMEBUFFER, targets[k].fb);
          gl.clearColor(0, 0, 0, 0);
          gl.clear(gl.COLOR_BUFFER_BIT);
          draw(k ? over.albedo : over.normal, whole, k ? 2 : 0);
          shown.forEach(function (t) {
            draw(k ? t.gl.albedo : t.gl.normal, clipRect(t.x, t.y, t.w, t.h), k ? 2 : 1);
          });
        });
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      },
      shade: function (s, mode) {
        gl.useProgram(shade);
        gl.viewport(0, 0, canvas.width, canvas.height);
        gl.activeTexture(gl.TEXTURE0);
        gl.bindTexture(gl.TEXTURE_2D, targets[0].tex);
        gl.activeTexture(gl.TEXTURE1);
        gl.bindTexture(gl.TEXTURE_2D, targets[1].tex);
        gl.uniform1i(u.uNormal, 0);
        gl.uniform1i(u.uAlbedo, 1);
        gl.uniform4f(u.uRect, -1, -1, 1, 1);
        gl.uniform2f(u.uSize, canvas.width, canvas.height);
        gl.uniform3f(u.uLight, s.light[0], s.light[1], s.light[2]);
        gl.uniform1f(u.uMode, mode);
        gl.uniform1f(u.uSpecular, s.specular);
        gl.uniform1f(u.uShininess, s.shininess);
        gl.uniform1f(u.uDiffuse, s.diffuse);
        gl.uniform1f(u.uGain, s.gain);
        gl.uniform1f(u.uRadius, s.radius * dpr);
        gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
      }
    };
  }

  // --- 2D canvas fallback -------------------------------------------------------------------
  function overviewPixels() {
    if (!overview.np) {
      overview.np = pixelsOf(overview.normal, OW, OH);
      overview.ap = pixelsOf(overview.albedo, OW, OH);
    }
    return overview;
  }
  function tilePixels(t) {
    if (!t.np) {
      t.np = pixelsOf(t.normal, t.w, t.h);
      t.ap = pixelsOf(t.albedo, t.w, t.h);
    }
    return t;
  }

  /* The normal (unit, photometric frame) and albedo (8-bit sRGB codes) of full-resolution
     pixel (ix, iy) from the finest source loaded, or null where unsolved. */
  function sample(ix, iy, allowTiles) {
    if (ix < 0 || iy < 0 || ix >= W || iy >= H) { return null; }
    var px, q, x, y, z, len;
    if (allowTiles && TILES) {
      var t = tiles[Math.floor(iy / TILES.size) + "," + Math.floor(ix / TILES.size)];
      if (t && t.ready) {
        tilePixels(t);
        q = 4 * ((Math.floor(iy) - t.y) * t.w + (Math.floor(ix) - t.x));
        px = t.np;
        x = px[q] / 127.5 - 1; y = px[q + 1] / 127.5 - 1; z = px[q + 2] / 127.5 - 1;
        len = Math.sqrt(x * x + y * y + z * z);
        if (len < 0.5) { return null; }
        return { n: [x / len, y / len, z / len], a: [t.ap[q], t.ap[q + 1], t.ap[q + 2]], full: true };
      }
    }
    var o = overviewPixels();
    var ox = Math.min(OW - 1, Math.floor(ix * OW / W)), oy = Math.min(OH - 1, Math.floor(iy * OH / H));
    q = 4 * (oy * OW + ox);
    px = o.np;
    if (px[q + 3] < 128) { return null; }
    x = px[q] / 127.5 - 1; y = px[q + 1] / 127.5 - 1; z = px[q + 2] / 127.5 - 1;
    len = Math.sqrt(x * x + y * y + z * z) || 1;
    return { n: [x / len, y / len, z / len], a: [o.ap[q], o.ap[q + 1], o.ap[q + 2]], full: OW === W };
  }

  function boxBlur(src, dst, w, h, r, horizontal) {
    var n = horizontal ? w : h, m = horizontal ? h : w, step = horizontal ? 1 : w, stride = horizontal ? w : 1;
    for (var line = 0; line < m; line++) {
      var base = line * stride, sum = 0, count = 0, i;
      for (i = 0; i < Math.min(r, n); i++) { sum += src[base + i * step]; count++; }
      for (i = 0; i < n; i++) {
        if (i + r < n) { sum += src[base + (i + r) * step]; count++; }
        if (i - r - 1 >= 0) { sum -= src[base + (i - r - 1) * step]; count--; }
        dst[base + i * step] = sum / count;
      }
    }
  }

  function canvasRenderer(canvas) {
    var ctx = canvas.getContext("2d");
    if (!ctx) { return null; }
    var w = 0, h = 0, count = 0, gx, gy, gz, gs, gr, gg, gb, out;
    var STEPS = 16384;
    var encode = new Uint8ClampedArray(STEPS + 1);
    for (var k = 0; k <= STEPS; k++) {
      var lin = k / STEPS;
      encode[k] = Math.round(255 * (lin <= 0.0031308 ? 12.92 * lin : 1.055 * Math.pow(lin, 1 / 2.4) - 0.055));
    }
    function srgb(v) { return encode[Math.round((v > 1 ? 1 : v < 0 ? 0 : v) * STEPS)]; }

    function blurred(r) {   // Gaussian-like (two box passes) of the solved normals, per channel
      var chans = [new Float32Array(count), new Float32Array(count), new Float32Array(count), new Float32Array(count)];
      var tmp = new Float32Array(count), box = Math.max(1, Math.round(r / 1.4));
      for (var p = 0; p < count; p++) {
        chans[0][p] = gx[p] * gs[p]; chans[1][p] = gy[p] * gs[p]; chans[2][p] = gz[p] * gs[p]; chans[3][p] = gs[p];
      }
      chans.forEach(function (c) {
        boxBlur(c, tmp, w, h, box, true); boxBlur(tmp, c, w, h, box, false);
        boxBlur(c, tmp, w, h, box, true); boxBlur(tmp, c, w, h, box, false);
      });
      return chans;
    }

    return {
      name: "2d",
      addTile: function () {},
      gather: function () {   // the nearest full-resolution (or overview) pixel per screen pixel
        w = canvas.width; h = canvas.height;
        if (w * h !== count) {
          count = w * h;
          gx = new Float32Array(count); gy = new Float32Array(count); gz = new Float32Array(count);
          gs = new Uint8Array(count);
          gr = new Uint8Array(count); gg = new Uint8Array(count); gb = new Uint8Array(count);
          out = ctx.createImageData(w, h);
        }
        var shown = shownTiles(), size = TILES ? TILES.size : 1, cols = TILES ? TILES.cols : 1;
        state.tilesShown = shown.length;
        var grid = {};
        shown.forEach(function (t) { grid[t.row * cols + t.col] = tilePixels(t); });
        var o = overviewPixels(), onp = o.np, oap = o.ap;
        var column = new Int32Array(w), ocolumn = new Int32Array(w), sx, p;
        for (sx = 0; sx < w; sx++) {
          var fx = state.centre[0] + ((sx + 0.5) / dpr - css.w / 2) / state.zoom;
          column[sx] = fx < 0 || fx >= W ? -1 : Math.floor(fx);
          ocolumn[sx] = Math.min(OW - 1, Math.floor(column[sx] * OW / W));
        }
        for (var sy = 0; sy < h; sy++) {
          var fy = state.centre[1] + ((sy + 0.5) / dpr - css.h / 2) / state.zoom;
          var iy = Math.floor(fy), row = sy * w;
          if (fy < 0 || fy >= H) { gs.fill(0, row, row + w); continue; }
          var orow = Math.min(OH - 1, Math.floor(iy * OH / H)) * OW, trow = Math.floor(iy / size) * cols;
          for (sx = 0; sx < w; sx++) {
            p = row + sx;
            var ix = column[sx];
            if (ix < 0) { gs[p] = 0; continue; }
            var t = grid[trow + Math.floor(ix / size)], q, px, ap, x, y, z, len;
            if (t) {
              q = 4 * ((iy - t.y) * t.w + (ix - t.x)); px = t.np; ap = t.ap;
              x = px[q] / 127.5 - 1; y = px[q + 1] / 127.5 - 1; z = px[q + 2] / 127.5 - 1;
              len = Math.sqrt(x * x + y * y + z * z);
              if (len < 0.5) { gs[p] = 0; continue; }
            } else {
              q = 4 * (orow + ocolumn[sx]); px = onp; ap = oap;
              if (px[q + 3] < 128) { gs[p] = 0; continue; }
              x = px[q] / 127.5 - 1; y = px[q + 1] / 127.5 - 1; z = px[q + 2] / 127.5 - 1;
              len = Math.sqrt(x * x + y * y + z * z) || 1;
            }
            gs[p] = 1; gx[p] = x / len; gy[p] = y / len; gz[p] = z / len;
            gr[p] = ap[q]; gg[p] = ap[q + 1]; gb[p] = ap[q + 2];
          }
        }
      },
      shade: function (s, mode) {
        var o = out.data, lx = s.light[0], ly = s.light[1], lz = s.light[2];
        var hx = lx, hy = ly, hz = lz + 1, hl = Math.sqrt(hx * hx + hy * hy + hz * hz) || 1;
        hx /= hl; hy /= hl; hz /= hl;
        var blur = mode === MODES.unsharp ? blurred(s.radius * dpr) : null;
        for (var p = 0; p < count; p++) {
          var q = 4 * p;
          o[q + 3] = 255;
          if (!gs[p]) { o[q] = 0; o[q + 1] = 0; o[q + 2] = 0; continue; }
          if (mode === MODES.albedo) { o[q] = gr[p]; o[q + 1] = gg[p]; o[q + 2] = gb[p]; continue; }
          var nx = gx[p], ny = gy[p], nz = gz[p];
          if (mode === MODES.normal) {
            o[q] = Math.round((nx + 1) * 127.5); o[q + 1] = Math.round((ny + 1) * 127.5); o[q + 2] = Math.round((nz + 1) * 127.5);
            continue;
          }
          if (blur) {
            var wsum = Math.max(blur[3][p], 1e-6);
            nx += s.gain * (nx - blur[0][p] / wsum); ny += s.gain * (ny - blur[1][p] / wsum); nz += s.gain * (nz - blur[2][p] / wsum);
            var len = Math.sqrt(nx * nx + ny * ny + nz * nz) || 1;
            nx /= len; ny /= len; nz /= len;
          }
          var lambert = nx * lx + ny * ly + nz * lz;
          if (lambert < 0) { lambert = 0; }
          var lobe = 0;
          if (lambert > 0 && (mode === MODES.specular || mode === MODES.enhance)) {
            var nh = nx * hx + ny * hy + nz * hz;
            lobe = s.specular * Math.pow(nh > 0 ? nh : 0, s.shininess);
          }
          var kd = mode === MODES.enhance ? s.diffuse : 1;
          o[q] = srgb(kd * LINEAR[gr[p]] * lambert + lobe);
          o[q + 1] = srgb(kd * LINEAR[gg[p]] * lambert + lobe);
          o[q + 2] = srgb(kd * LINEAR[gb[p]] * lambert + lobe);
        }
        ctx.putImageData(out, 0, 0);
      }
    };
  }

  // --- drawing -------------------------------------------------------------------------------
  var pending = false, gatherNeeded = true;
  function redraw() {
    if (pending || !state.renderer) { return; }
    pending = true;
    window.requestAnimationFrame(function () {
      pending = false;
      if (gatherNeeded) { state.renderer.gather(); gatherNeeded = false; }
      var mode = state.view === "relight" ? MODES[state.mode] : MODES[state.view];
      if (mode !== undefined) { state.renderer.shade(state, mode); }
      state.frames += 1;
      if (state.frames === 1) { state.firstFrameMs = window.performance.now(); }
      showLight();
      writeHash();
    });
  }
  function geometryChanged() {
    gatherNeeded = true;
    requestTiles();
    placeMap();
    drawOverlay();
    showZoom();
    redraw();
  }

  function setLight(l) {
    state.light = l;
    redraw();
  }
  function unitLight(x, y) {
    var d = Math.sqrt(x * x + y * y);
    if (d > 1) { x /= d; y /= d; d = 1; }
    return [x, y, Math.sqrt(Math.max(0, 1 - d * d))];
  }
  state.setLight = function (x, y) { setLight(unitLight(x, y)); };

  function lightUnder(target, clientX, clientY) {
    var r = target.getBoundingClientRect();
    var half = Math.min(r.width, r.height) / 2;
    return unitLight((clientX - (r.left + r.width / 2)) / half,
                     -(clientY - (r.top + r.height / 2)) / half);
  }

  // --- the view: zoom and pan ----------------------------------------------------------------
  function minZoom() { return Math.min(fitZoom(), 1 / dpr); }   // a small result reaches 1:1
  function setView(zoom, centre) {
    var fit = minZoom();
    state.zoom = clamp(zoom, fit, Math.max(fit, MAX_ZOOM / dpr));
    var hw = css.w / 2 / state.zoom, hh = css.h / 2 / state.zoom;
    var c = [hw * 2 >= W ? W / 2 : clamp(centre[0], hw, W - hw),
             hh * 2 >= H ? H / 2 : clamp(centre[1], hh, H - hh)];
    if (Math.abs(state.zoom * dpr - 1) < 1e-9) {   // 1:1: pixel edges on device pixels
      c = [Math.round(c[0] - css.w * dpr / 2) + css.w * dpr / 2, Math.round(c[1] - css.h * dpr / 2) + css.h * dpr / 2];
    }
    state.centre = c;
    geometryChanged();
  }
  function zoomAbout(factor, x, y) {   // keep the image point under (x, y) CSS px in place
    var before = toImage(x, y);
    var zoom = clamp(state.zoom * factor, minZoom(), Math.max(minZoom(), MAX_ZOOM / dpr));
    setView(zoom, [before[0] - (x - css.w / 2) / zoom, before[1] - (y - css.h / 2) / zoom]);
  }
  function oneToOne() { setView(1 / dpr, state.centre); }   // one image pixel per device pixel

  function layout() {
    var canvas = el("relight"), stage = el("stage");
    var width = Math.max(200, stage.parentNode.clientWidth);
    var height = width * H / W, cap = Math.max(200, 0.78 * window.innerHeight);
    if (height > cap) { height = cap; width = height * W / H; }
    var first = css.w === 1;
    var keep = first ? null : state.zoom / fitZoom();
    css = { w: Math.round(width), h: Math.round(height) };
    dpr = window.devicePixelRatio || 1;
    canvas.style.width = css.w + "px";
    canvas.style.height = css.h + "px";
    canvas.width = Math.round(css.w * dpr);
    canvas.height = Math.round(css.h * dpr);
    stage.style.height = css.h + "px";   // the stage is the canvas's box: overlay, map, bar
    stage.style.width = css.w + "px";
    setView(first ? fitZoom() : keep * fitZoom(), first ? [W / 2, H / 2] : state.centre);
  }

  function showZoom() {
    var full = useTiles();
    el("zoom-readout").textContent = "zoom " + fixed(100 * state.zoom * dpr, state.zoom * dpr < 0.1 ? 1 : 0) + "\u00a0%";
    var q = TILES ? "full resolution from tiles of JPEG quality " + TILES.normal_quality +
      " (normals, 4:4:4) and " + TILES.albedo_quality + " (albedo), loaded as you zoom" : "";
    var shown = full ? "Shown: " + q + (state.loading ? " (" + state.loading + " loading)" : "") + "." :
      "Shown: the " + OW + " \u00d7 " + OH + " overview (1/" + fixed(W / OW, 0) + ")" +
      (TILES ? "; zoom in for " + q + "." : "; it is the full resolution.");
    el("resolution").textContent = shown;
    scaleBar();
  }

  // --- measuring -----------------------------------------------------------------------------
  var depthGrid = null;
  function depthAt(ix, iy) {   // the depth at a full-resolution point (bilinear), null if none
    var g = D.depth_grid;
    if (!g || !depthGrid) { return null; }
    var gw = g.size[0], gh = g.size[1];
    var x = ix * gw / W - 0.5, y = iy * gh / H - 0.5;
    var x0 = clamp(Math.floor(x), 0, gw - 1), y0 = clamp(Math.floor(y), 0, gh - 1);
    var x1 = Math.min(gw - 1, x0 + 1), y1 = Math.min(gh - 1, y0 + 1);
    var fx = clamp(x - x0, 0, 1), fy = clamp(y - y0, 0, 1), sum = 0, weight = 0;
    [[x0, y0, (1 - fx) * (1 - fy)], [x1, y0, fx * (1 - fy)], [x0, y1, (1 - fx) * fy], [x1, y1, fx * fy]].forEach(function (c) {
      var q = 4 * (c[1] * gw + c[0]), code = depthGrid[q] * 256 + depthGrid[q + 1];
      if (code > 0 && c[2] > 0) { sum += c[2] * (g.offset + (code - 1) * g.step); weight += c[2]; }
    });
    return weight > 0 ? sum / weight : null;
  }

  var S = (D && D.scale) || { units: "px" };
  /* A point in space from a full-resolution image point: back-projected at its depth (mm)
     where calibrated, else (u, v, depth) in pixel widths (depth only where it is in those). */
  function spacePoint(ix, iy) {
    var z = depthAt(ix, iy);
    if (S.units === "mm") {
      var zz = S.depth_metric && z !== null ? z : S.z_mm, K = S.K;
      return [(ix - 0.5 - K[2]) * zz / K[0], (iy - 0.5 - K[3]) * zz / K[1], zz];
    }
    var inPixels = /^pixel/.test(S.depth_units || "");
    return [ix, iy, inPixels && z !== null ? z : 0];
  }
  function distance(a, b) {
    var p = spacePoint(a[0], a[1]), q = spacePoint(b[0], b[1]);
    return Math.sqrt(Math.pow(p[0] - q[0], 2) + Math.pow(p[1] - q[1], 2) + Math.pow(p[2] - q[2], 2));
  }
  function unitName() { return S.units === "mm" ? "mm" : "px"; }
  function cssPerUnit() {   // screen CSS pixels per mm (at the object's depth) or per pixel
    return S.units === "mm" ? state.zoom * S.K[0] / S.z_mm : state.zoom;
  }

  function niceFactor(target) {
    if (!(target > 0) || !isFinite(target)) { return 1; }
    var p = Math.pow(10, Math.floor(Math.log10(target)));
    var m = target / p;
    return (m >= 5 ? 5 : m >= 2 ? 2 : 1) * p;
  }

  function scaleBar() {
    var per = cssPerUnit(), length = niceFactor(120 / per);
    el("scalebar-line").style.width = (length * per).toFixed(1) + "px";
    el("scalebar-label").textContent = (length >= 1 ? length : length.toPrecision(1)) + " " + unitName() +
      (S.units === "mm" ? "" : " (full-resolution pixels)");
    state.scaleBar = { length: length, units: unitName(), css: length * per };
  }

  function drawOverlay() {
    var o = el("overlay");
    while (o.firstChild) { o.removeChild(o.firstChild); }
    o.setAttribute("viewBox", "0 0 " + css.w + " " + css.h);
    var m = state.measure;
    if (!m) { return; }
    var a = toCss(m.a[0], m.a[1]), b = toCss(m.b[0], m.b[1]);
    svg(o, "line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], stroke: "#000", "stroke-width": 4 });
    svg(o, "line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], stroke: "#f0b429", "stroke-width": 2 });
    [a, b].forEach(function (p) { svg(o, "circle", { cx: p[0], cy: p[1], r: 4, fill: "#f0b429", stroke: "#000" }); });
    var label = svg(o, "text", { x: (a[0] + b[0]) / 2 + 8, y: (a[1] + b[1]) / 2 - 8, fill: "#f0b429",
                                  stroke: "#000", "stroke-width": 3, "paint-order": "stroke", "font-size": 14 });
    label.textContent = fixed(m.length, m.length < 10 ? 2 : 1) + " " + unitName();
  }

  function measureLine(a, b) {
    var length = distance(a, b);
    state.measure = { a: a, b: b, length: length, units: unitName() };
    var planar = Math.hypot(b[0] - a[0], b[1] - a[1]);
    el("measure-box").hidden = false;
    el("measure-readout").textContent = "Length " + fixed(length, 2) + " " + unitName() +
      (S.units === "mm" ? " (each end back-projected at its depth through the calibration " + (S.source || "") + ")" :
        " (full-resolution pixel widths: no calibration with a metric depth)") +
      " over " + fixed(planar, 1) + " image pixels, from (" + fixed(a[0], 1) + ", " + fixed(a[1], 1) + ") to (" +
      fixed(b[0], 1) + ", " + fixed(b[1], 1) + ").";
    profile(a, b);
    drawOverlay();
  }
  state.measureLine = measureLine;

  function profile(a, b) {   // depth along the line, drawn as height (toward the camera)
    var plot = el("profile");
    while (plot.firstChild) { plot.removeChild(plot.firstChild); }
    var N = 200, pts = [], lo = Infinity, hi = -Infinity;
    var total = distance(a, [a[0] + (b[0] - a[0]), a[1] + (b[1] - a[1])]);
    for (var k = 0; k <= N; k++) {
      var t = k / N, z = depthAt(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]));
      if (z === null) { pts.push(null); continue; }
      var height = -z;
      pts.push([t * total, height]);
      lo = Math.min(lo, height); hi = Math.max(hi, height);
    }
    state.profile = pts;
    var PW = 640, PH = 180, L = 60, R = 10, T = 12, B = 30;
    svg(plot, "rect", { x: L, y: T, width: PW - L - R, height: PH - T - B, fill: "#1f2228" });
    if (!isFinite(lo)) {
      var none = svg(plot, "text", { x: L + 10, y: PH / 2 });
      none.textContent = D.depth_grid ? "no solved depth along this line" : "this result has no depth (solve with --depth)";
      return;
    }
    if (hi - lo < 1e-9) { hi = lo + 1e-3; }
    var path = [], pen = false;
    pts.forEach(function (p) {
      if (!p) { pen = false; return; }
      var x = L + (PW - L - R) * p[0] / Math.max(total, 1e-9), y = T + (PH - T - B) * (hi - p[1]) / (hi - lo);
      path.push((pen ? "L" : "M") + x.toFixed(1) + " " + y.toFixed(1));
      pen = true;
    });
    svg(plot, "path", { d: path.join(" "), fill: "none", stroke: "#f0b429", "stroke-width": 1.5 });
    var u = S.units === "mm" && S.depth_metric ? "mm" : "px";
    [[hi, T + 4], [lo, PH - B]].forEach(function (v) {
      var t = svg(plot, "text", { x: L - 4, y: v[1], "text-anchor": "end" });
      t.textContent = fixed(v[0] - lo, 2) + " " + u;
    });
    var xl = svg(plot, "text", { x: PW - R, y: PH - 8, "text-anchor": "end" });
    xl.textContent = fixed(total, 1) + " " + unitName() + " along the line";
    var yl = svg(plot, "text", { x: L + 4, y: T + 14 });
    yl.textContent = "height toward the camera (relative, range " + fixed(hi - lo, 3) + " " + u + ")";
  }

  // --- pointer: values, light, pan, measure, pinch ------------------------------------------
  function cssPoint(e) {
    var r = el("relight").getBoundingClientRect();
    return [e.clientX - r.left, e.clientY - r.top];
  }

  function showPointer(e) {
    var p = cssPoint(e), i = toImage(p[0], p[1]);
    if (i[0] < 0 || i[1] < 0 || i[0] >= W || i[1] >= H) { el("pointer").textContent = "\u00a0"; return; }
    var v = sample(i[0], i[1], useTiles()), z = depthAt(i[0], i[1]);
    var text = "pixel (" + Math.floor(i[0]) + ", " + Math.floor(i[1]) + ")";
    if (!v) { text += ": not solved"; } else {
      text += ": normal (" + v.n.map(function (c) { return fixed(c, 3); }).join(", ") + ")" +
        ", albedo sRGB (" + v.a.join(", ") + ")" + (v.full ? "" : " [overview]");
      if (z !== null) {
        text += ", depth " + fixed(z, 3) + " " + (S.depth_metric ? "mm" : /^pixel/.test(S.depth_units || "") ? "px" : "");
      }
    }
    el("pointer").textContent = text;
    state.pointer = { pixel: [Math.floor(i[0]), Math.floor(i[1])], value: v, depth: z };
  }

  function interaction() {
    var stage = el("stage"), pointers = {}, action = null, last = null, pinch = null;
    stage.addEventListener("pointerdown", function (e) {
      pointers[e.pointerId] = cssPoint(e);
      if (stage.setPointerCapture) { stage.setPointerCapture(e.pointerId); }
      var ids = Object.keys(pointers);
      if (ids.length === 2) {
        var p = pointers[ids[0]], q = pointers[ids[1]];
        pinch = { d: Math.hypot(p[0] - q[0], p[1] - q[1]), m: [(p[0] + q[0]) / 2, (p[1] + q[1]) / 2] };
        action = "pinch";
      } else if (e.button === 1 || e.shiftKey || state.tool === "pan") {
        action = "pan";
      } else if (state.tool === "measure") {
        action = "measure";
        var i = toImage(pointers[e.pointerId][0], pointers[e.pointerId][1]);
        measureStart = [clamp(i[0], 0, W), clamp(i[1], 0, H)];
      } else {
        action = "light";
        setLight(lightUnder(el("relight"), e.clientX, e.clientY));
      }
      last = pointers[e.pointerId];
      e.preventDefault();
    });
    var measureStart = null;
    stage.addEventListener("pointermove", function (e) {
      showPointer(e);
      if (!(e.pointerId in pointers)) { return; }
      var p = cssPoint(e);
      pointers[e.pointerId] = p;
      if (action === "pinch") {
        var ids = Object.keys(pointers);
        if (ids.length < 2) { return; }
        var a = pointers[ids[0]], b = pointers[ids[1]];
        var d = Math.hypot(a[0] - b[0], a[1] - b[1]), m = [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2];
        state.centre = [state.centre[0] - (m[0] - pinch.m[0]) / state.zoom, state.centre[1] - (m[1] - pinch.m[1]) / state.zoom];
        zoomAbout(d / Math.max(pinch.d, 1), m[0], m[1]);
        pinch = { d: d, m: m };
      } else if (action === "pan") {
        setView(state.zoom, [state.centre[0] - (p[0] - last[0]) / state.zoom, state.centre[1] - (p[1] - last[1]) / state.zoom]);
      } else if (action === "measure") {
        var i = toImage(p[0], p[1]);
        measureLine(measureStart, [clamp(i[0], 0, W), clamp(i[1], 0, H)]);
      } else if (action === "light") {
        setLight(lightUnder(el("relight"), e.clientX, e.clientY));
      }
      last = p;
    });
    ["pointerup", "pointercancel"].forEach(function (name) {
      stage.addEventListener(name, function (e) {
        delete pointers[e.pointerId];
        if (Object.keys(pointers).length === 0) { action = null; pinch = null; }
      });
    });
    stage.addEventListener("wheel", function (e) {
      e.preventDefault();
      var dy = e.deltaY * (e.deltaMode === 1 ? 33 : e.deltaMode === 2 ? 400 : 1);
      var p = cssPoint(e);
      zoomAbout(Math.exp(-dy * 0.0015), p[0], p[1]);
    }, { passive: false });
    stage.addEventListener("pointerleave", function () { el("pointer").textContent = "\u00a0"; });
  }

  // --- the URL hash: what one sees, as a link ----------------------------------------------
  var hashWritten = "";
  function writeHash() {
    if (!state.ready) { return; }
    var l = state.light;
    var parts = ["view=" + state.view, "mode=" + state.mode,
                 "light=" + fixed(l[0], 3) + "," + fixed(l[1], 3),
                 "zoom=" + (state.zoom * dpr).toPrecision(4),
                 "centre=" + fixed(state.centre[0], 1) + "," + fixed(state.centre[1], 1)];
    if (state.mode === "specular" || state.mode === "enhance") {
      parts.push("ks=" + fixed(state.specular, 2), "shininess=" + fixed(state.shininess, 0));
    }
    if (state.mode === "enhance") { parts.push("kd=" + fixed(state.diffuse, 2)); }
    if (state.mode === "unsharp") { parts.push("gain=" + fixed(state.gain, 1), "radius=" + fixed(state.radius, 0)); }
    var hash = "#" + parts.join("&");
    if (hash !== hashWritten && hash !== window.location.hash) {
      hashWritten = hash;
      window.history.replaceState(null, "", hash);
    }
  }

  function readHash() {
    var h = new URLSearchParams(window.location.hash.replace(/^#/, ""));
    function num(name, lo, hi) {
      var v = Number(h.get(name));
      return h.get(name) !== null && isFinite(v) ? clamp(v, lo, hi) : null;
    }
    if (h.get("view") && LEGENDS[h.get("view")] && (h.get("view") === "relight" || D.maps[h.get("view")])) { state.view = h.get("view"); }
    if (h.get("mode") && MODES[h.get("mode")] !== undefined && MODES[h.get("mode")] < 4) { state.mode = h.get("mode"); }
    var light = (h.get("light") || "").split(",").map(Number);
    if (light.length === 2 && light.every(isFinite)) { state.light = unitLight(light[0], light[1]); }
    [["ks", "specular", 0, 1], ["shininess", "shininess", 2, 200], ["kd", "diffuse", 0, 1],
     ["gain", "gain", 0, 10], ["radius", "radius", 1, 24]].forEach(function (p) {
      var v = num(p[0], p[2], p[3]);
      if (v !== null) { state[p[1]] = v; }
    });
    var zoom = num("zoom", 1e-4, MAX_ZOOM), centre = (h.get("centre") || "").split(",").map(Number);
    return { zoom: zoom, centre: centre.length === 2 && centre.every(isFinite) ? centre : null };
  }

  // --- views and modes -----------------------------------------------------------------------
  var LEGENDS = {
    relight: function () {
      var s = state;
      if (s.mode === "specular") {
        return "Lambertian + Blinn-Phong specular relighting: linear albedo \u00d7 max(0, n\u00b7l) + " + fixed(s.specular, 2) +
          " \u00d7 max(0, n\u00b7h)^" + fixed(s.shininess, 0) + " (h halfway between the light and the view), then sRGB.";
      }
      if (s.mode === "enhance") {
        return "Specular enhancement: " + fixed(s.diffuse, 2) + " \u00d7 albedo \u00d7 max(0, n\u00b7l) + " + fixed(s.specular, 2) +
          " \u00d7 max(0, n\u00b7h)^" + fixed(s.shininess, 0) + ", then sRGB: colour turned down, a highlight on every surface shows its shape.";
      }
      if (s.mode === "unsharp") {
        return "Normal unsharp masking, Lambertian: n\u2032 = normalize(n + " + fixed(s.gain, 1) + " \u00d7 (n \u2212 blur(n))), blur over " +
          fixed(s.radius, 0) + " screen pixels; shading albedo \u00d7 max(0, n\u2032\u00b7l), then sRGB. Exaggerates fine relief.";
      }
      return "Lambertian relighting: linear albedo \u00d7 max(0, n\u00b7l), then sRGB.";
    },
    normal: function () { return "Normal map: RGB = (n + 1) / 2, x right, y up, z toward the camera."; },
    albedo: function () { return "Albedo (sRGB; white = 99.5th percentile inside the mask)."; },
    depth: function () {
      var d = (D.legends || {}).depth || {};
      return "Depth, hill-shaded (lit from the upper left); units: " + (d.units || "-") + ". Overview resolution.";
    },
    residual: function () {
      var r = (D.legends || {}).residual || {};
      return "RMS fit residual per pixel relative to its albedo, black = 0 to yellow = " +
        percent(r.top, 1) + " (median " + percent(r.median, 1) + "). Overview resolution.";
    },
    coverage: function () {
      var c = (D.legends || {}).coverage || {};
      return "Samples used per pixel, dark = 0 to yellow = " + (c.top || "-") +
        " (3 needed; fewer leaves the pixel unsolved). Overview resolution.";
    }
  };
  var TOOL_HINT = { light: "Drag on the picture or the disc to move the light.",
                    pan: "Drag to pan.", measure: "Drag a line to measure it." };

  function placeMap() {   // the overview-only maps follow the view too
    var map = el("map");
    if (map.hidden) { return; }
    var a = toCss(0, 0);
    map.style.left = a[0] + "px";
    map.style.top = a[1] + "px";
    map.style.width = W * state.zoom + "px";
    map.style.height = H * state.zoom + "px";
    map.style.imageRendering = state.zoom * W / OW > 1 ? "pixelated" : "auto";
  }

  function showLegend() {
    el("legend").textContent = LEGENDS[state.view]() + " " + TOOL_HINT[state.tool] +
      " Wheel or pinch to zoom; Shift-drag or the middle button pans.";
  }

  function showView(name) {
    state.view = name;
    document.querySelectorAll("#views button").forEach(function (b) {
      b.classList.toggle("on", b.getAttribute("data-view") === name);
    });
    var map = el("map"), drawn = MODES[name] !== undefined || name === "relight";
    map.hidden = drawn;
    if (!drawn) { map.src = D.maps[name]; placeMap(); }
    el("modes").hidden = name !== "relight";
    showControls();
    showLegend();
    redraw();
  }

  function showControls() {
    document.querySelectorAll("#modes button").forEach(function (b) {
      b.classList.toggle("on", b.getAttribute("data-mode") === state.mode);
    });
    document.querySelectorAll("#controls label[data-for]").forEach(function (label) {
      label.hidden = state.view !== "relight" || label.getAttribute("data-for").split(" ").indexOf(state.mode) < 0;
    });
    [["specular", "specular"], ["shininess", "shininess"], ["diffuse", "diffuse"], ["usm-gain", "gain"],
     ["usm-radius", "radius"]].forEach(function (p) { el(p[0]).value = state[p[1]]; });
  }

  function setMode(name) {
    state.mode = name;
    showControls();
    showLegend();
    redraw();
  }

  function setTool(name) {
    state.tool = name;
    document.querySelectorAll("#toolbar button[data-tool]").forEach(function (b) {
      b.classList.toggle("on", b.getAttribute("data-tool") === name);
    });
    el("stage").className = "tool-" + name;
    showLegend();
  }

  /* The picture as the stage shows it, with the measuring line and the scale bar, as PNG. */
  function snapshot() {
    var canvas = el("relight"), name = ((D.session || {}).name || "result") + "-" + state.view +
      (state.view === "relight" ? "-" + state.mode : "") + ".png";
    var shot = document.createElement("canvas");
    shot.width = canvas.width;
    shot.height = canvas.height;
    var ctx = shot.getContext("2d");
    ctx.fillStyle = "#000";
    ctx.fillRect(0, 0, shot.width, shot.height);
    if (!el("map").hidden) {   // a map view: the picture as placed on the stage
      var a = toCss(0, 0);
      ctx.imageSmoothingEnabled = state.zoom * W / OW <= 1;
      ctx.drawImage(el("map"), a[0] * dpr, a[1] * dpr, W * state.zoom * dpr, H * state.zoom * dpr);
    } else {
      ctx.drawImage(canvas, 0, 0);
    }
    ctx.scale(dpr, dpr);
    ctx.strokeStyle = "#f0b429";
    ctx.fillStyle = "#f0b429";
    ctx.lineWidth = 2;
    ctx.font = "14px sans-serif";
    if (state.measure) {
      var p = toCss(state.measure.a[0], state.measure.a[1]), q = toCss(state.measure.b[0], state.measure.b[1]);
      ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
      ctx.fillText(fixed(state.measure.length, state.measure.length < 10 ? 2 : 1) + " " + unitName(),
                   (p[0] + q[0]) / 2 + 8, (p[1] + q[1]) / 2 - 8);
    }
    var bar = state.scaleBar;
    if (bar) {
      ctx.strokeStyle = ctx.fillStyle = "#fff";
      ctx.beginPath(); ctx.moveTo(12, css.h - 30); ctx.lineTo(12, css.h - 24); ctx.lineTo(12 + bar.css, css.h - 24);
      ctx.lineTo(12 + bar.css, css.h - 30); ctx.stroke();
      ctx.fillText(el("scalebar-label").textContent, 12, css.h - 8);
    }
    shot.toBlob(function (blob) {
      var link = el("snapshot-link");
      if (link.href) { URL.revokeObjectURL(link.href); }
      link.href = URL.createObjectURL(blob);
      link.download = name;
      state.snapshot = { name: name, bytes: blob.size, width: shot.width, height: shot.height, url: link.href };
      link.click();
    }, "image/png");
  }

  function setupControls() {
    document.querySelectorAll("#views button").forEach(function (b) {
      var name = b.getAttribute("data-view");
      if (name !== "relight" && MODES[name] === undefined && !D.maps[name]) { b.disabled = true; b.title = "not in this result"; }
      b.addEventListener("click", function () { if (!b.disabled) { showView(name); } });
    });
    document.querySelectorAll("#modes button").forEach(function (b) {
      b.addEventListener("click", function () { setMode(b.getAttribute("data-mode")); });
    });
    document.querySelectorAll("#toolbar button[data-tool]").forEach(function (b) {
      b.addEventListener("click", function () { setTool(b.getAttribute("data-tool")); });
    });
    [["specular", "specular"], ["shininess", "shininess"], ["diffuse", "diffuse"], ["usm-gain", "gain"],
     ["usm-radius", "radius"]].forEach(function (p) {
      el(p[0]).addEventListener("input", function (e) { state[p[1]] = Number(e.target.value); showLegend(); redraw(); });
    });
    el("reset").addEventListener("click", function () { setLight([0, 0, 1]); });
    el("zoom-fit").addEventListener("click", function () { setView(fitZoom(), [W / 2, H / 2]); });
    el("zoom-one").addEventListener("click", oneToOne);
    el("zoom-in").addEventListener("click", function () { zoomAbout(2, css.w / 2, css.h / 2); });
    el("zoom-out").addEventListener("click", function () { zoomAbout(0.5, css.w / 2, css.h / 2); });
    el("snapshot").addEventListener("click", snapshot);
    window.addEventListener("resize", function () { if (state.ready) { layout(); } });
    window.addEventListener("hashchange", function () {
      if (window.location.hash === hashWritten) { return; }
      var v = readHash();
      showView(state.view);
      setMode(state.mode);
      setView(v.zoom ? v.zoom / dpr : state.zoom, v.centre || state.centre);
    });
  }

  // --- light pad -----------------------------------------------------------------------------
  var padDot = null;
  function drawPad() {
    var pad = el("pad");
    svg(pad, "circle", { cx: 0, cy: 0, r: 1, fill: "#1f2228", stroke: "#556", "stroke-width": 0.02 });
    svg(pad, "circle", { cx: 0, cy: 0, r: 0.5, fill: "none", stroke: "#334", "stroke-width": 0.01 });
    (D.lights || []).forEach(function (l, k) {
      var dot = svg(pad, "circle", { cx: l[0], cy: -l[1], r: 0.06, fill: "#7aa2f7" });
      var title = svg(dot, "title", {});
      title.textContent = "LED light " + k;
    });
    padDot = svg(pad, "circle", { cx: 0, cy: 0, r: 0.09, fill: "#f0b429", stroke: "#000", "stroke-width": 0.02 });
    var down = false;
    pad.addEventListener("pointerdown", function (e) {
      down = true;
      if (pad.setPointerCapture) { pad.setPointerCapture(e.pointerId); }
      setLight(lightUnder(pad, e.clientX, e.clientY));
      e.preventDefault();
    });
    pad.addEventListener("pointermove", function (e) { if (down) { setLight(lightUnder(pad, e.clientX, e.clientY)); } });
    ["pointerup", "pointercancel"].forEach(function (n) { pad.addEventListener(n, function () { down = false; }); });
  }

  function showLight() {
    var l = state.light;
    var elevation = Math.asin(Math.max(-1, Math.min(1, l[2]))) * 180 / Math.PI;
    var azimuth = Math.atan2(l[1], l[0]) * 180 / Math.PI;
    el("light-readout").textContent = "light (" + fixed(l[0], 2) + ", " + fixed(l[1], 2) + ", " +
      fixed(l[2], 2) + ")  elevation " + fixed(elevation, 0) + "\u00b0, azimuth " + fixed(azimuth, 0) + "\u00b0";
    if (padDot) { padDot.setAttribute("cx", l[0]); padDot.setAttribute("cy", -l[1]); }
  }

  // --- panels --------------------------------------------------------------------------------
  function rows(table, items) {
    items.forEach(function (item) {
      if (item[1] === null || item[1] === undefined || item[1] === "") { return; }
      var tr = add(table, "tr");
      add(tr, "td", item[0]);
      add(tr, "td", item[1], item[2]);
    });
  }

  function qualityPanel() {
    var q = D.quality || {};
    var flagged = q.flagged_share_per_image;
    rows(el("quality"), [
      ["method", q.method],
      ["coverage", q.coverage === null ? null : percent(q.coverage, 1) + " of the mask (" +
        q.solved_pixels + " of " + q.mask_pixels + " pixels)", q.coverage !== null && q.coverage < 0.9 ? "bad" : "ok"],
      ["residual", q.residual_median === null ? null : "median " + percent(q.residual_median, 1) +
        ", 90\u00a0% below " + percent(q.residual_p90, 1) + " (RMS, relative to the albedo)"],
      ["fitted distance", q.distance_mm === null ? null : fixed(q.distance_mm, 1) + " mm" +
        (q.distance_converged ? " (converged)" : " (not converged)"), q.distance_converged === false ? "bad" : null],
      ["saturated or dark", q.flagged_share === null || q.flagged_share === undefined ? null :
        percent(q.flagged_share, 1) + " of the samples inside the mask" +
        (flagged ? " (per frame: " + flagged.map(function (v) { return (100 * v).toFixed(0); }).join(", ") + " %)" : ""),
        q.flagged_share > 0.25 ? "bad" : null],
      ["light spread", q.light_condition_number === null ? null : "condition number " + fixed(q.light_condition_number, 2)],
      ["resolution", D.full_size[0] + " \u00d7 " + D.full_size[1] + (q.preview_scale > 1 ? " (preview 1/" + q.preview_scale + ")" : "") +
        "; overview " + D.size[0] + " \u00d7 " + D.size[1] + (TILES ? ", full resolution in " + TILES.count + " tiles" : "")],
      ["lengths", S.units === "mm" ? "mm, from the calibration " + (S.source || "") +
        (S.depth_metric ? " and the metric depth" : " at the fitted distance " + fixed(S.z_mm, 1) + " mm") :
        "full-resolution pixel widths (no calibration with a metric depth)"]
    ]);
  }

  /* The LED plot and table in one convention, the photometric frame: x right, y up, z toward
     the camera (seen from the camera); calibrated positions are turned from the camera frame
     (x right, y down, z forward) by (x, -y, -z). */
  function ledsPanel() {
    var leds = D.leds || {};
    var plot = el("leds");
    var S2 = 320, M = 34;
    svg(plot, "line", { x1: S2 / 2, y1: M / 2, x2: S2 / 2, y2: S2 - M / 2, stroke: "#333a44" });
    svg(plot, "line", { x1: M / 2, y1: S2 / 2, x2: S2 - M / 2, y2: S2 / 2, stroke: "#333a44" });
    var points, sigmas = null, unit, note;
    if (leds.kind === "positions") {
      points = leds.positions_mm.map(function (p) { return [p[0], -p[1]]; });
      sigmas = leds.uncertainty_mm;
      unit = "mm";
    } else {
      points = (D.lights || []).map(function (l) { return [l[0], l[1]]; });
      unit = "";
    }
    var extent = 0;
    points.forEach(function (p) { extent = Math.max(extent, Math.abs(p[0]), Math.abs(p[1])); });
    extent = extent > 0 ? extent * 1.15 : 1;
    var scale = (S2 / 2 - M) / extent;
    var magnify = 1;
    if (sigmas && sigmas.some(function (s) { return s; })) {
      var largest = 0;
      sigmas.forEach(function (s) { if (s) { largest = Math.max(largest, s[0], s[1]); } });
      magnify = Math.max(1, niceFactor(0.05 * extent / Math.max(largest, 1e-9)));
    }
    svg(plot, "circle", { cx: S2 / 2, cy: S2 / 2, r: 4, fill: "none", stroke: "#9aa0a8" });
    points.forEach(function (p, k) {
      var cx = S2 / 2 + p[0] * scale, cy = S2 / 2 - p[1] * scale;   // y up: drawn upward
      if (sigmas && sigmas[k]) {
        svg(plot, "ellipse", { cx: cx, cy: cy, rx: Math.max(0.5, sigmas[k][0] * magnify * scale),
                               ry: Math.max(0.5, sigmas[k][1] * magnify * scale),
                               fill: "rgba(240,180,41,0.25)", stroke: "#f0b429" });
      }
      svg(plot, "circle", { cx: cx, cy: cy, r: 3, fill: "#7aa2f7" });
      var label = svg(plot, "text", { x: cx + 6, y: cy - 6 });
      label.textContent = String(k);
    });
    var axis = svg(plot, "text", { x: S2 - 6, y: S2 / 2 + 16, "text-anchor": "end" });
    axis.textContent = "x \u2192 " + unit;
    var up = svg(plot, "text", { x: S2 / 2 + 4, y: M / 2 + 8 });
    up.textContent = "y \u2191 " + unit;
    var bar = svg(plot, "text", { x: 6, y: S2 - 6 });
    bar.textContent = (leds.kind === "positions" ? "\u00b1" + fixed(extent, 0) + " mm" : "unit disc");
    var frame = "x right, y up, z toward the camera (the photometric frame, seen from the camera)";
    if (leds.kind === "positions") {
      note = "LED positions, " + frame + ", mm; the lens at the centre. Ellipses: 1\u03c3 \u00d7 " +
        magnify + ". Calibration " + (leds.source || "") + (leds.date ? ", " + leds.date : "") +
        (leds.gains_measured === false ? "; gains not measured" : "") + ".";
      var table = el("led-table");
      var head = add(table, "tr");
      ["LED", "x", "y", "z", "\u03c3 (mm)", "gain", "res px"].forEach(function (h) { add(head, "td", h); });
      leds.positions_mm.forEach(function (p, k) {
        var tr = add(table, "tr");
        var s = sigmas && sigmas[k];
        [k, fixed(p[0], 1), fixed(-p[1], 1), fixed(-p[2], 1),
         s ? fixed(Math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2]), 2) : "-",
         fixed(leds.gains[k], 3), fixed(leds.residual_px && leds.residual_px[k], 2)].forEach(function (v) { add(tr, "td", v); });
      });
    } else {
      note = "No calibration file: the light directions the solve used (" + (leds.source || "lights") +
        "), " + frame + "." + (leds.note ? " " + leds.note : "");
    }
    el("leds-note").textContent = note;
  }

  function downloadsPanel() {
    var list = el("downloads");
    (D.downloads || []).forEach(function (f) {
      var li = add(list, "li");
      var a = add(li, "a", f.name);
      a.href = f.href;
      a.setAttribute("download", f.name);
      add(li, "span", " " + (f.bytes >= 1e6 ? fixed(f.bytes / 1e6, 1) + " MB" : fixed(f.bytes / 1e3, 0) + " kB") +
        (f.what ? " \u2014 " + f.what : ""), "dim");
    });
    if (!(D.downloads || []).length) { add(list, "li", "the result's files are not beside this page", "dim"); }
  }

  function exposure(camera) {
    var parts = [];
    if (camera.shutter_speed_s) {
      var t = camera.shutter_speed_s;
      parts.push(t < 1 ? "1/" + Math.round(1 / t) + " s" : fixed(t, 1) + " s");
    }
    if (camera.aperture) { parts.push("f/" + camera.aperture); }
    if (camera.iso) { parts.push("ISO " + Math.round(camera.iso)); }
    return parts.join(", ");
  }

  function metaPanel() {
    var s = D.session || {};
    var camera = s.camera || {};
    rows(el("meta"), [
      ["session", s.name], ["captured", s.created ? s.created.replace("T", " ") : null],
      ["status", s.status], ["camera", [camera.model, camera.serial].filter(Boolean).join(", ")],
      ["lens", camera.lens], ["exposure", exposure(camera)],
      ["frames", camera.size ? camera.size[0] + " \u00d7 " + camera.size[1] + ", " + (camera.image_format || "") : null],
      ["lights from", s.lights_source], ["mask", s.mask],
      ["solve time", s.solved && s.solved.total_s ? fixed(s.solved.total_s, 2) + " s" : null],
      ["depth units", D.maps.depth ? s.depth_units : null], ["software", s.software]
    ]);
    el("title").textContent = "Smart Flash \u2014 " + (s.name || "result");
    document.title = "Smart Flash " + (s.name || "result");
    el("subtitle").textContent = [s.created ? s.created.replace("T", " ").slice(0, 19) : null,
      (D.quality || {}).method, camera.model].filter(Boolean).join(" \u00b7 ");
  }

  function framesStrip() {
    var strip = el("frames");
    (D.frames || []).forEach(function (f) {
      var fig = add(strip, "figure");
      var holder = fig;
      if (f.href) {   // the JPEG (or PNG) a browser shows; never a RAW file
        holder = add(fig, "a");
        holder.href = f.href;
        holder.title = "open " + f.href.split("/").pop();
      }
      if (f.uri) {
        var img = add(holder, "img");
        img.src = f.uri;
        img.alt = f.name;
      } else {
        add(holder, "div", "no preview", "none");
      }
      var caption = add(fig, "figcaption", f.led === null ? "ambient (LEDs off)" : "LED " + f.led);
      if (f.light) {
        add(caption, "br");
        var use = add(caption, "a", "(" + f.light.map(function (v) { return fixed(v, 2); }).join(", ") + ")");
        use.href = "#";
        use.title = "relight from this LED's direction";
        use.addEventListener("click", function (e) {
          e.preventDefault();
          showView("relight");
          setLight(f.light);
        });
      }
    });
  }

  function fail(err) {
    state.error = String(err && err.message || err);
    var p = document.createElement("p");
    p.className = "warn";
    p.textContent = "The viewer could not start: " + state.error;
    document.body.insertBefore(p, document.body.firstChild);
  }

  function start() {
    if (!D) { fail("data.js is missing or unreadable (keep it beside index.html)"); return; }
    if (params.get("from") === "collection") {
      // A collection page elsewhere than the stick's (a batch's) names itself by a relative
      // path: only "../" steps to an .html file are taken, nothing that could run.
      var back = params.get("back");
      if (back && /^(\.\.\/)+[\w.-]+\.html$/.test(back)) { el("collection-link").href = back; }
      el("collection-link").hidden = false;
    }
    metaPanel();
    qualityPanel();
    ledsPanel();
    downloadsPanel();
    framesStrip();
    var fromHash = readHash();
    setupControls();
    drawPad();
    interaction();
    setTool("light");
    Promise.all([loadImage(D.maps.normal), loadImage(D.maps.albedo)]).then(function (images) {
      overview = { normal: images[0], albedo: images[1] };
      var canvas = el("relight");
      var renderer = null;
      if (params.get("renderer") !== "2d") {
        try {
          renderer = webglRenderer(canvas);
        } catch (err) {
          console.warn("WebGL unavailable, drawing with the 2D canvas: " + err.message);
          var fresh = canvas.cloneNode(false);   // a canvas keeps its first context kind
          canvas.parentNode.replaceChild(fresh, canvas);
          canvas = fresh;
        }
      }
      state.renderer = renderer || canvasRenderer(canvas);
      el("renderer").textContent = "drawn with " + (state.renderer.name === "webgl" ? "WebGL" : "2D canvas");
      state.ready = true;
      layout();
      if (fromHash.zoom) { setView(fromHash.zoom / dpr, fromHash.centre || [W / 2, H / 2]); }
      showView(state.view);
      // the depth for measuring, after the first picture (it is not needed to draw)
      return D.depth_grid ? loadImage(D.depth_grid.uri).then(function (image) {
        depthGrid = pixelsOf(image, D.depth_grid.size[0], D.depth_grid.size[1]);
        state.depthReady = true;
      }) : null;
    }).catch(fail);
  }

  start();
})();
