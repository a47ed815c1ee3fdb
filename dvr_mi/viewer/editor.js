// The transfer-function editor of dvr-mi's viewer: a canvas with the data's histogram (log
// counts) behind the opacity curve (ParaView's opacity Points: x in the data's units, opacity per
// unit distance), and a colour bar with its colour points (RGBPoints, sRGB) below.
//   drag a point: move it (x between its neighbours); double-click: add a point;
//   click a point then Delete (or Backspace): remove it (the first and last stay);
//   click a colour point: choose its colour.
// It reads the state `tf_doc`, `tf_histogram`, `tf_range`, `tf_units` and sends each edit with
// trame.trigger("tf_edit", [doc, dragging]).
(function () {
  const PAD = 8, BAR = 18, R = 5, THROTTLE_MS = 10;   // (as the image area's mouse events)
  let canvas = null, doc = null, hist = null, range = [0, 1], units = "";
  let selected = null, drag = null, lastSent = 0, pending = null;

  function opacity() { return doc[0].Points; }
  function colours() { return doc[0].RGBPoints; }
  function view() {
    const w = canvas.width, h = canvas.height;
    const lo = Math.min(range[0], colours()[0], opacity()[0]);
    const hi = Math.max(range[1], colours()[colours().length - 4], opacity()[opacity().length - 4]);
    return { w, h, lo, hi: hi > lo ? hi : lo + 1, top: PAD, bottom: h - BAR - 2 * PAD };
  }
  const X = (v, x) => PAD + (x - v.lo) / (v.hi - v.lo) * (v.w - 2 * PAD);
  const XV = (v, px) => v.lo + (px - PAD) / (v.w - 2 * PAD) * (v.hi - v.lo);
  const Y = (v, a) => v.bottom - a * (v.bottom - v.top);
  const YV = (v, py) => Math.min(1, Math.max(0, (v.bottom - py) / (v.bottom - v.top)));

  function draw() {
    if (!canvas || !doc) return;
    const g = canvas.getContext("2d"), v = view();
    g.clearRect(0, 0, v.w, v.h);
    g.fillStyle = "#1e1e1e"; g.fillRect(0, 0, v.w, v.h);
    if (hist) {                                   // log counts, in the data's units
      const [edges, counts] = hist, top = Math.max(...counts) || 1;
      g.fillStyle = "#555";
      for (let i = 0; i < counts.length; i++) {
        const x0 = X(v, edges[i]), x1 = X(v, edges[i + 1]);
        const y = v.bottom - counts[i] / top * (v.bottom - v.top);
        g.fillRect(x0, y, Math.max(1, x1 - x0), v.bottom - y);
      }
    }
    const p = opacity();
    g.strokeStyle = "#eee"; g.lineWidth = 1.5; g.beginPath();
    for (let i = 0; i < p.length; i += 4) {
      const x = X(v, p[i]), y = Y(v, p[i + 1]);
      i ? g.lineTo(x, y) : g.moveTo(x, y);
    }
    g.stroke();
    for (let i = 0; i < p.length; i += 4) {
      g.fillStyle = selected && selected.kind === "opacity" && selected.i === i ? "#ffb300" : "#fff";
      g.beginPath(); g.arc(X(v, p[i]), Y(v, p[i + 1]), R, 0, 2 * Math.PI); g.fill();
    }
    const c = colours(), y0 = v.h - BAR - PAD;      // the colour bar
    const grad = g.createLinearGradient(PAD, 0, v.w - PAD, 0);
    for (let i = 0; i < c.length; i += 4) {
      const t = Math.min(1, Math.max(0, (X(v, c[i]) - PAD) / (v.w - 2 * PAD)));
      grad.addColorStop(t, `rgb(${255 * c[i + 1]}, ${255 * c[i + 2]}, ${255 * c[i + 3]})`);
    }
    g.fillStyle = grad; g.fillRect(PAD, y0, v.w - 2 * PAD, BAR);
    for (let i = 0; i < c.length; i += 4) {
      g.strokeStyle = selected && selected.kind === "colour" && selected.i === i ? "#ffb300" : "#fff";
      g.lineWidth = 2; g.strokeRect(X(v, c[i]) - 3, y0 - 2, 6, BAR + 4);
    }
    g.fillStyle = "#aaa"; g.font = "11px sans-serif";
    g.fillText(`${v.lo.toPrecision(4)}${units ? " " + units : ""}`, PAD, v.h - 1);
    const right = `${v.hi.toPrecision(4)}${units ? " " + units : ""}`;
    g.fillText(right, v.w - PAD - g.measureText(right).width, v.h - 1);
  }

  function hit(e) {
    const v = view(), r = canvas.getBoundingClientRect();
    const px = (e.clientX - r.left) * canvas.width / r.width, py = (e.clientY - r.top) * canvas.height / r.height;
    const p = opacity(), c = colours();
    for (let i = 0; i < p.length; i += 4) {
      if (Math.hypot(X(v, p[i]) - px, Y(v, p[i + 1]) - py) <= R + 3) return { kind: "opacity", i, px, py };
    }
    if (py >= v.h - BAR - PAD - 4) {
      for (let i = 0; i < c.length; i += 4) if (Math.abs(X(v, c[i]) - px) <= 5) return { kind: "colour", i, px, py };
      return { kind: "bar", px, py };
    }
    return { kind: "none", px, py };
  }

  function send(dragging) {                      // a drag's edits at most every THROTTLE_MS, the last one too
    const now = performance.now();
    clearTimeout(pending);
    if (!dragging || now - lastSent >= THROTTLE_MS) {
      lastSent = now;
      window.trame.trigger("tf_edit", [doc, dragging]);
    } else {
      pending = setTimeout(() => send(true), THROTTLE_MS - (now - lastSent));
    }
  }

  function move(e) {
    if (!drag) return;
    const v = view(), h = hit(e), list = drag.kind === "opacity" ? opacity() : colours(), i = drag.i;
    const first = i === 0, last = i === list.length - 4;
    let x = XV(v, h.px);
    const lo = first ? -Infinity : list[i - 4], hi = last ? Infinity : list[i + 4];
    x = Math.min(Math.max(x, lo + 1e-6 * (v.hi - v.lo)), hi - 1e-6 * (v.hi - v.lo));
    list[i] = x;
    if (drag.kind === "opacity") list[i + 1] = YV(v, h.py);
    draw(); send(true);
  }

  function attach(el) {
    canvas = el;
    canvas.addEventListener("mousedown", (e) => {
      const h = hit(e);
      selected = h.kind === "opacity" || h.kind === "colour" ? { kind: h.kind, i: h.i } : null;
      drag = selected;
      if (h.kind === "colour") pickColour(h.i);
      canvas.focus(); draw();
    });
    window.addEventListener("mousemove", move);
    window.addEventListener("mouseup", () => { if (drag) { drag = null; send(false); } });
    canvas.addEventListener("dblclick", (e) => {
      const h = hit(e), v = view();
      if (h.kind === "opacity" || h.kind === "colour") return;
      const x = XV(v, h.px);
      if (h.kind === "bar") insert(colours(), x, (l, j) => [x, l[j + 1], l[j + 2], l[j + 3]]);
      else insert(opacity(), x, () => [x, YV(v, h.py), 0.5, 0]);
      draw(); send(false);
    });
    canvas.addEventListener("keydown", (e) => {
      if (!selected || !(e.key === "Delete" || e.key === "Backspace")) return;
      const list = selected.kind === "opacity" ? opacity() : colours();
      if (selected.i === 0 || selected.i === list.length - 4 || list.length <= 8) return;
      list.splice(selected.i, 4); selected = null; draw(); send(false);
    });
    draw();
  }

  function insert(list, x, row) {                // keep the points in increasing x
    let j = 0;
    while (j < list.length && list[j] < x) j += 4;
    const k = Math.max(0, Math.min(j - 4, list.length - 4));
    list.splice(j, 0, ...row(list, k));
  }

  function pickColour(i) {
    const input = document.createElement("input");
    input.type = "color";
    const c = colours(), hex = (t) => Math.round(255 * t).toString(16).padStart(2, "0");
    input.value = `#${hex(c[i + 1])}${hex(c[i + 2])}${hex(c[i + 3])}`;
    input.addEventListener("input", () => {
      const v = input.value;
      for (let k = 0; k < 3; k++) c[i + 1 + k] = parseInt(v.substr(1 + 2 * k, 2), 16) / 255;
      draw(); send(true);
    });
    input.addEventListener("change", () => send(false));
    input.click();
  }

  function pointAt(kind, row) {                 // the page coordinates of a point (for tests)
    const v = view(), r = canvas.getBoundingClientRect(), i = 4 * row;
    const px = kind === "opacity" ? X(v, opacity()[i]) : X(v, colours()[i]);
    const py = kind === "opacity" ? Y(v, opacity()[i + 1]) : v.h - PAD - BAR / 2;
    return { x: r.left + px * r.width / canvas.width, y: r.top + py * r.height / canvas.height };
  }

  window.dvrEditor = { canvas: () => canvas, doc: () => doc, selected: () => selected, pointAt };   // for tests

  function start() {
    const t = window.trame, el = document.getElementById("tf-editor");
    if (!t || !t.state || !el) return setTimeout(start, 50);
    t.state.watch(["tf_doc", "tf_histogram", "tf_range", "tf_units"], (d, h, r, u) => {
      if (!drag) doc = JSON.parse(JSON.stringify(d));
      hist = h; range = r || range; units = u || "";
      draw();
    });
    attach(el);
  }
  start();
})();
