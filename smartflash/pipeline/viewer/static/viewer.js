/* Smart Flash viewer: relight a photometric-stereo result in the browser, from file://.
 *
 * Everything comes from data.js (window.SMARTFLASH_VIEWER, written by smartflash): the maps
 * as data URIs, whose pixels a file:// page may read (sibling image files it may not).
 * Relighting is Lambertian, linear albedo x max(0, n . l), plus an optional Blinn-Phong lobe
 * ks x max(0, n . h)^shininess (h halfway between the light and the viewer, +z), then the sRGB
 * curve (IEC 61966-2-1): the same formula in the WebGL shader and in the 2D-canvas fallback
 * (used where WebGL is missing, or forced with ?renderer=2d). Dragging on the picture puts the
 * light above the pointer: x right, y up, on the unit hemisphere over the picture's centre.
 * window.smartflashViewer exposes the state (light, renderer, frames drawn) for tests.
 */
(function () {
  "use strict";

  var D = window.SMARTFLASH_VIEWER;
  var params = new URLSearchParams(window.location.search);
  var state = { light: [0, 0, 1], specular: 0, shininess: 40, renderer: null, ready: false,
                view: "relight", frames: 0, error: null };
  window.smartflashViewer = state;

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

  function loadImage(uri) {
    return new Promise(function (resolve, reject) {
      var img = new Image();
      img.onload = function () { resolve(img); };
      img.onerror = function () { reject(new Error("a picture in data.js could not be decoded")); };
      img.src = uri;
    });
  }

  // --- WebGL ------------------------------------------------------------------------------
  var VERTEX = [
    "attribute vec2 aPos;",
    "varying vec2 vUv;",
    "void main() {",
    "  vUv = vec2(0.5 + 0.5 * aPos.x, 0.5 - 0.5 * aPos.y);",  // image row 0 at the top
    "  gl_Position = vec4(aPos, 0.0, 1.0);",
    "}"].join("\n");
  var FRAGMENT = [
    "precision highp float;",
    "uniform sampler2D uNormal;",
    "uniform sampler2D uAlbedo;",
    "uniform vec3 uLight;",
    "uniform float uSpecular;",
    "uniform float uShininess;",
    "varying vec2 vUv;",
    "vec3 toLinear(vec3 c) {",
    "  return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), c));",
    "}",
    "vec3 toSrgb(vec3 c) {",
    "  c = clamp(c, 0.0, 1.0);",
    "  return mix(12.92 * c, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), c));",
    "}",
    "void main() {",
    "  vec4 coded = texture2D(uNormal, vUv);",
    "  if (coded.a < 0.5) { gl_FragColor = vec4(0.0, 0.0, 0.0, 1.0); return; }",
    "  vec3 n = normalize(coded.rgb * 2.0 - 1.0);",
    "  float lambert = max(dot(n, uLight), 0.0);",
    "  vec3 h = normalize(uLight + vec3(0.0, 0.0, 1.0));",
    "  float lobe = lambert > 0.0 ? uSpecular * pow(max(dot(n, h), 0.0), uShininess) : 0.0;",
    "  vec3 colour = toLinear(texture2D(uAlbedo, vUv).rgb) * lambert + vec3(lobe);",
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

  function texture(gl, unit, image) {
    var tex = gl.createTexture();
    gl.activeTexture(gl.TEXTURE0 + unit);
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.pixelStorei(gl.UNPACK_COLORSPACE_CONVERSION_WEBGL, gl.NONE);
    gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, false);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, image);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    return tex;
  }

  function webglRenderer(canvas, normal, albedo) {
    var gl = canvas.getContext("webgl", { antialias: false, alpha: false,
                                          preserveDrawingBuffer: true });
    if (!gl) { return null; }
    var program = gl.createProgram();
    gl.attachShader(program, compile(gl, gl.VERTEX_SHADER, VERTEX));
    gl.attachShader(program, compile(gl, gl.FRAGMENT_SHADER, FRAGMENT));
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) {
      throw new Error("WebGL program: " + gl.getProgramInfoLog(program));
    }
    gl.useProgram(program);
    var buffer = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
    var position = gl.getAttribLocation(program, "aPos");
    gl.enableVertexAttribArray(position);
    gl.vertexAttribPointer(position, 2, gl.FLOAT, false, 0, 0);
    texture(gl, 0, normal);
    texture(gl, 1, albedo);
    gl.uniform1i(gl.getUniformLocation(program, "uNormal"), 0);
    gl.uniform1i(gl.getUniformLocation(program, "uAlbedo"), 1);
    var uLight = gl.getUniformLocation(program, "uLight");
    var uSpecular = gl.getUniformLocation(program, "uSpecular");
    var uShininess = gl.getUniformLocation(program, "uShininess");
    gl.viewport(0, 0, canvas.width, canvas.height);
    return {
      name: "webgl",
      draw: function (s) {
        gl.uniform3f(uLight, s.light[0], s.light[1], s.light[2]);
        gl.uniform1f(uSpecular, s.specular);
        gl.uniform1f(uShininess, s.shininess);
        gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
      }
    };
  }

  // --- 2D canvas fallback -------------------------------------------------------------------
  function pixelsOf(image, w, h) {
    var scratch = document.createElement("canvas");
    scratch.width = w;
    scratch.height = h;
    var ctx = scratch.getContext("2d");
    ctx.drawImage(image, 0, 0, w, h);
    return ctx.getImageData(0, 0, w, h).data;
  }

  function canvasRenderer(canvas, normal, albedo) {
    var ctx = canvas.getContext("2d");
    if (!ctx) { return null; }
    var w = canvas.width, h = canvas.height, count = w * h;
    var np = pixelsOf(normal, w, h), ap = pixelsOf(albedo, w, h);
    var nx = new Float32Array(count), ny = new Float32Array(count), nz = new Float32Array(count);
    var ar = new Float32Array(count), ag = new Float32Array(count), ab = new Float32Array(count);
    var solved = new Uint8Array(count);
    var linear = new Float32Array(256);
    for (var c = 0; c < 256; c++) {
      var v = c / 255;
      linear[c] = v <= 0.04045 ? v / 12.92 : Math.pow((v + 0.055) / 1.055, 2.4);
    }
    for (var i = 0; i < count; i++) {
      var x = np[4 * i] / 127.5 - 1, y = np[4 * i + 1] / 127.5 - 1, z = np[4 * i + 2] / 127.5 - 1;
      var len = Math.sqrt(x * x + y * y + z * z) || 1;
      nx[i] = x / len; ny[i] = y / len; nz[i] = z / len;
      solved[i] = np[4 * i + 3] >= 128 ? 1 : 0;
      ar[i] = linear[ap[4 * i]]; ag[i] = linear[ap[4 * i + 1]]; ab[i] = linear[ap[4 * i + 2]];
    }
    var STEPS = 16384;
    var encode = new Uint8ClampedArray(STEPS + 1);
    for (var k = 0; k <= STEPS; k++) {
      var lin = k / STEPS;
      encode[k] = Math.round(255 * (lin <= 0.0031308 ? 12.92 * lin : 1.055 * Math.pow(lin, 1 / 2.4) - 0.055));
    }
    var out = ctx.createImageData(w, h);
    var o = out.data;
    return {
      name: "2d",
      draw: function (s) {
        var lx = s.light[0], ly = s.light[1], lz = s.light[2];
        var hx = lx, hy = ly, hz = lz + 1, hl = Math.sqrt(hx * hx + hy * hy + hz * hz) || 1;
        hx /= hl; hy /= hl; hz /= hl;
        for (var p = 0; p < count; p++) {
          var q = 4 * p;
          o[q + 3] = 255;
          if (!solved[p]) { o[q] = 0; o[q + 1] = 0; o[q + 2] = 0; continue; }
          var lambert = nx[p] * lx + ny[p] * ly + nz[p] * lz;
          if (lambert < 0) { lambert = 0; }
          var lobe = 0;
          if (lambert > 0 && s.specular > 0) {
            var nh = nx[p] * hx + ny[p] * hy + nz[p] * hz;
            lobe = s.specular * Math.pow(nh > 0 ? nh : 0, s.shininess);
          }
          var r = ar[p] * lambert + lobe, g = ag[p] * lambert + lobe, b = ab[p] * lambert + lobe;
          o[q] = encode[Math.round((r > 1 ? 1 : r) * STEPS)];
          o[q + 1] = encode[Math.round((g > 1 ? 1 : g) * STEPS)];
          o[q + 2] = encode[Math.round((b > 1 ? 1 : b) * STEPS)];
        }
        ctx.putImageData(out, 0, 0);
      }
    };
  }

  // --- light and interaction --------------------------------------------------------------
  function unitLight(x, y) {
    var d = Math.sqrt(x * x + y * y);
    if (d > 1) { x /= d; y /= d; d = 1; }
    return [x, y, Math.sqrt(Math.max(0, 1 - d * d))];
  }

  function lightUnder(target, clientX, clientY) {
    var r = target.getBoundingClientRect();
    var half = Math.min(r.width, r.height) / 2;
    return unitLight((clientX - (r.left + r.width / 2)) / half,
                     -(clientY - (r.top + r.height / 2)) / half);
  }

  var pending = false;
  function redraw() {
    if (pending || !state.renderer) { return; }
    pending = true;
    window.requestAnimationFrame(function () {
      pending = false;
      state.renderer.draw(state);
      state.frames += 1;
      showLight();
    });
  }

  function setLight(l) {
    state.light = l;
    redraw();
  }
  state.setLight = function (x, y) { setLight(unitLight(x, y)); };

  function draggable(target) {
    var down = false;
    target.addEventListener("pointerdown", function (e) {
      down = true;
      if (target.setPointerCapture) { target.setPointerCapture(e.pointerId); }
      setLight(lightUnder(target, e.clientX, e.clientY));
      e.preventDefault();
    });
    target.addEventListener("pointermove", function (e) {
      if (down) { setLight(lightUnder(target, e.clientX, e.clientY)); }
    });
    ["pointerup", "pointercancel"].forEach(function (name) {
      target.addEventListener(name, function () { down = false; });
    });
  }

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
    draggable(pad);
  }

  function showLight() {
    var l = state.light;
    var elevation = Math.asin(Math.max(-1, Math.min(1, l[2]))) * 180 / Math.PI;
    var azimuth = Math.atan2(l[1], l[0]) * 180 / Math.PI;
    el("light-readout").textContent = "light (" + fixed(l[0], 2) + ", " + fixed(l[1], 2) + ", " +
      fixed(l[2], 2) + ")  elevation " + fixed(elevation, 0) + "\u00b0, azimuth " + fixed(azimuth, 0) + "\u00b0";
    if (padDot) { padDot.setAttribute("cx", l[0]); padDot.setAttribute("cy", -l[1]); }
  }

  // --- views ---------------------------------------------------------------------------------
  var LEGENDS = {
    relight: function () {
      return "Lambertian relighting: linear albedo \u00d7 max(0, n\u00b7l), then sRGB. Drag on the picture or the disc.";
    },
    normal: function () { return "Normal map: RGB = (n + 1) / 2, x right, y up, z toward the camera."; },
    albedo: function () { return "Albedo (sRGB; white = 99.5th percentile inside the mask)."; },
    depth: function () {
      var d = (D.legends || {}).depth || {};
      return "Depth, hill-shaded (lit from the upper left); units: " + (d.units || "-") + ".";
    },
    residual: function () {
      var r = (D.legends || {}).residual || {};
      return "RMS fit residual per pixel relative to its albedo, black = 0 to yellow = " +
        percent(r.top, 1) + " (median " + percent(r.median, 1) + ").";
    },
    coverage: function () {
      var c = (D.legends || {}).coverage || {};
      return "Samples used per pixel, dark = 0 to yellow = " + (c.top || "-") +
        " (3 needed; fewer leaves the pixel unsolved).";
    }
  };

  function showView(name) {
    state.view = name;
    document.querySelectorAll("#views button").forEach(function (b) {
      b.classList.toggle("on", b.getAttribute("data-view") === name);
    });
    var canvas = el("relight"), map = el("map");
    canvas.hidden = name !== "relight";
    map.hidden = name === "relight";
    if (name !== "relight") { map.src = D.maps[name]; }
    el("legend").textContent = LEGENDS[name]();
  }

  function setupViews() {
    document.querySelectorAll("#views button").forEach(function (b) {
      var name = b.getAttribute("data-view");
      if (name !== "relight" && !D.maps[name]) { b.disabled = true; b.title = "not in this result"; }
      b.addEventListener("click", function () { if (!b.disabled) { showView(name); } });
    });
    el("specular").addEventListener("input", function (e) { state.specular = Number(e.target.value); redraw(); });
    el("shininess").addEventListener("input", function (e) { state.shininess = Number(e.target.value); redraw(); });
    el("reset").addEventListener("click", function () { setLight([0, 0, 1]); });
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
        "; viewer " + D.size[0] + " \u00d7 " + D.size[1]]
    ]);
  }

  function niceFactor(target) {
    if (!(target > 0) || !isFinite(target)) { return 1; }
    var p = Math.pow(10, Math.floor(Math.log10(target)));
    var m = target / p;
    return (m >= 5 ? 5 : m >= 2 ? 2 : 1) * p;
  }

  function ledsPanel() {
    var leds = D.leds || {};
    var plot = el("leds");
    var S = 320, M = 34;
    svg(plot, "line", { x1: S / 2, y1: M / 2, x2: S / 2, y2: S - M / 2, stroke: "#333a44" });
    svg(plot, "line", { x1: M / 2, y1: S / 2, x2: S - M / 2, y2: S / 2, stroke: "#333a44" });
    var points, sigmas = null, unit, note;
    if (leds.kind === "positions") {
      points = leds.positions_mm.map(function (p) { return [p[0], p[1]]; });  // camera frame: y down
      sigmas = leds.uncertainty_mm;
      unit = "mm";
    } else {
      points = (D.lights || []).map(function (l) { return [l[0], -l[1]]; });   // photometric y up
      unit = "";
    }
    var extent = 0;
    points.forEach(function (p) { extent = Math.max(extent, Math.abs(p[0]), Math.abs(p[1])); });
    extent = extent > 0 ? extent * 1.15 : 1;
    var scale = (S / 2 - M) / extent;
    var magnify = 1;
    if (sigmas && sigmas.some(function (s) { return s; })) {
      var largest = 0;
      sigmas.forEach(function (s) { if (s) { largest = Math.max(largest, s[0], s[1]); } });
      magnify = Math.max(1, niceFactor(0.05 * extent / Math.max(largest, 1e-9)));
    }
    svg(plot, "circle", { cx: S / 2, cy: S / 2, r: 4, fill: "none", stroke: "#9aa0a8" });
    points.forEach(function (p, k) {
      var cx = S / 2 + p[0] * scale, cy = S / 2 + p[1] * scale;
      if (sigmas && sigmas[k]) {
        svg(plot, "ellipse", { cx: cx, cy: cy, rx: Math.max(0.5, sigmas[k][0] * magnify * scale),
                               ry: Math.max(0.5, sigmas[k][1] * magnify * scale),
                               fill: "rgba(240,180,41,0.25)", stroke: "#f0b429" });
      }
      svg(plot, "circle", { cx: cx, cy: cy, r: 3, fill: "#7aa2f7" });
      var label = svg(plot, "text", { x: cx + 6, y: cy - 6 });
      label.textContent = String(k);
    });
    var axis = svg(plot, "text", { x: S - M, y: S / 2 - 4 });
    axis.textContent = "x " + unit;
    var down = svg(plot, "text", { x: S / 2 + 4, y: S - M / 2 });
    down.textContent = leds.kind === "positions" ? "y (down) mm" : "-y";
    var bar = svg(plot, "text", { x: 6, y: 14 });
    bar.textContent = (leds.kind === "positions" ? "\u00b1" + fixed(extent, 0) + " mm" : "unit disc");
    if (leds.kind === "positions") {
      note = "Seen from the camera (x right, y down, mm; lens at the centre). Ellipses: 1\u03c3 \u00d7 " +
        magnify + ". Calibration " + (leds.source || "") + (leds.date ? ", " + leds.date : "") +
        (leds.gains_measured === false ? "; gains not measured" : "") + ".";
      var table = el("led-table");
      var head = add(table, "tr");
      ["LED", "x", "y", "z", "\u03c3 (mm)", "gain", "res px"].forEach(function (h) { add(head, "td", h); });
      leds.positions_mm.forEach(function (p, k) {
        var tr = add(table, "tr");
        var s = sigmas && sigmas[k];
        [k, fixed(p[0], 1), fixed(p[1], 1), fixed(p[2], 1),
         s ? fixed(Math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2]), 2) : "-",
         fixed(leds.gains[k], 3), fixed(leds.residual_px && leds.residual_px[k], 2)].forEach(function (v) { add(tr, "td", v); });
      });
    } else {
      note = "No calibration file: the light directions the solve used (" + (leds.source || "lights") +
        "), x right, y up." + (leds.note ? " " + leds.note : "");
    }
    el("leds-note").textContent = note;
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
      var link = add(fig, "a");
      link.href = f.href;
      link.title = "open " + f.name;
      if (f.uri) {
        var img = add(link, "img");
        img.src = f.uri;
        img.alt = f.name;
      } else {
        add(link, "div", "no preview", "none");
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
    framesStrip();
    setupViews();
    drawPad();
    showView("relight");
    Promise.all([loadImage(D.maps.normal), loadImage(D.maps.albedo)]).then(function (images) {
      var canvas = el("relight");
      canvas.width = D.size[0];
      canvas.height = D.size[1];
      var renderer = null;
      if (params.get("renderer") !== "2d") {
        try {
          renderer = webglRenderer(canvas, images[0], images[1]);
        } catch (err) {
          console.warn("WebGL unavailable, drawing with the 2D canvas: " + err.message);
          var fresh = canvas.cloneNode(false);   // a canvas keeps its first context kind
          canvas.parentNode.replaceChild(fresh, canvas);
          canvas = fresh;
        }
      }
      state.renderer = renderer || canvasRenderer(canvas, images[0], images[1]);
      el("renderer").textContent = "drawn with " + (state.renderer.name === "webgl" ? "WebGL" : "2D canvas");
      draggable(canvas);
      state.ready = true;
      redraw();
    }).catch(fail);
  }

  start();
})();
