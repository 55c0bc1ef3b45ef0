// ffarm report: sortable tables and episode replays. No library, no network: the page works from disk.
"use strict";

// --- Sortable tables: a click on a header sorts by that column (numbers by data-value), a second click reverses.
function sortTable(table, column, th) {
  const body = table.tBodies[0];
  const ascending = th.getAttribute("aria-sort") !== "ascending";
  const key = (row) => {
    const cell = row.cells[column];
    const value = cell.dataset.value !== undefined ? cell.dataset.value : cell.textContent.trim();
    const number = parseFloat(value);
    return value !== "" && !isNaN(number) ? number : value;
  };
  const rows = Array.from(body.rows);
  rows.sort((a, b) => {
    const x = key(a), y = key(b);
    const xn = typeof x === "number", yn = typeof y === "number";
    let order = xn && yn ? x - y : xn ? -1 : yn ? 1 : String(x).localeCompare(String(y));  // numbers before blanks
    return ascending ? order : -order;
  });
  for (const other of th.parentNode.children) other.removeAttribute("aria-sort");
  th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
  rows.forEach((row) => body.appendChild(row));
}

document.querySelectorAll("table.sortable").forEach((table) => {
  Array.from(table.tHead.rows[0].cells).forEach((th, column) => {
    th.tabIndex = 0;
    th.title = "sort by this column";
    th.addEventListener("click", () => sortTable(table, column, th));
    th.addEventListener("keydown", (e) => { if (e.key === "Enter") sortTable(table, column, th); });
  });
});

// --- Replays: the robot (base square, two links, joints, end-effector trace, target) at one frame,
// the voltage and error traces under it with a cursor; play / pause / scrub.
function bounds(points) {
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  for (const [x, y] of points) { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
  return { x0, x1, y0, y1 };
}

function drawRobot(canvas, data, frame, view) {
  const ctx = canvas.getContext("2d");
  const { width, height } = canvas;
  const scale = Math.min(width / (view.x1 - view.x0), height / (view.y1 - view.y0));
  const px = ([x, y]) => [(x - view.x0) * scale + (width - (view.x1 - view.x0) * scale) / 2,
                          height - ((y - view.y0) * scale + (height - (view.y1 - view.y0) * scale) / 2)];
  ctx.clearRect(0, 0, width, height);
  const path = (points, colour, dash) => {
    ctx.beginPath(); ctx.setLineDash(dash || []); ctx.strokeStyle = colour; ctx.lineWidth = 1.5;
    points.forEach((p, i) => { const [u, v] = px(p); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
    ctx.stroke(); ctx.setLineDash([]);
  };
  path(data.target, "#7fa7d9", [4, 3]);  // the desired path
  path(data.joints.slice(0, frame + 1).map((j) => j[2]), data.colour);  // the end-effector's trace so far
  const [x, y, th] = data.base[frame], b = data.base_size, c = Math.cos(th), s = Math.sin(th);
  ctx.beginPath();
  [[-1, -1], [1, -1], [1, 1], [-1, 1]].forEach(([u, v], i) => {
    const [p, q] = px([x + b * (c * u - s * v), y + b * (s * u + c * v)]);
    i ? ctx.lineTo(p, q) : ctx.moveTo(p, q);
  });
  ctx.closePath(); ctx.fillStyle = "#5a5a6e"; ctx.fill();
  const [j1, j2, ee] = data.joints[frame];
  ctx.beginPath(); ctx.strokeStyle = "#282828"; ctx.lineWidth = 5;
  [j1, j2, ee].forEach((p, i) => { const [u, v] = px(p); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
  ctx.stroke();
  for (const joint of [j1, j2]) { const [u, v] = px(joint); ctx.beginPath(); ctx.arc(u, v, 5, 0, 2 * Math.PI); ctx.fillStyle = "#c83c3c"; ctx.fill(); }
  const [eu, ev] = px(ee); ctx.beginPath(); ctx.arc(eu, ev, 4, 0, 2 * Math.PI); ctx.fillStyle = "#1e1e1e"; ctx.fill();
  const [tu, tv] = px(data.target[frame]); ctx.beginPath(); ctx.arc(tu, tv, 6, 0, 2 * Math.PI);
  ctx.strokeStyle = "#1e78dc"; ctx.lineWidth = 2; ctx.stroke();
}

function drawTraces(canvas, data, frame) {
  const ctx = canvas.getContext("2d");
  const { width, height } = canvas, half = height / 2, pad = 4, t = data.t, tEnd = t[t.length - 1] || 1;
  const u = (time) => 40 + (time / tEnd) * (width - 50);
  ctx.clearRect(0, 0, width, height);
  ctx.font = "11px sans-serif"; ctx.fillStyle = "#333";
  ctx.fillText("u (V)", 2, 12); ctx.fillText("error", 2, half + 12);
  const bound = data.voltage_bound || 1;
  [["#d62728", 0], ["#1f77b4", 1]].forEach(([colour, k]) => {
    ctx.beginPath(); ctx.strokeStyle = colour; ctx.lineWidth = 1;
    data.voltage.forEach((v, i) => { const y = half / 2 - (v[k] / bound) * (half / 2 - pad); i ? ctx.lineTo(u(t[i]), y) : ctx.moveTo(u(t[i]), y); });
    ctx.stroke();
  });
  const logs = data.error.map((e) => Math.log10(Math.max(e, 1e-6)));
  const lo = Math.min(...logs), hi = Math.max(...logs, lo + 1e-9);
  ctx.beginPath(); ctx.strokeStyle = data.colour; ctx.lineWidth = 1.2;
  logs.forEach((e, i) => { const y = height - pad - ((e - lo) / (hi - lo)) * (half - 2 * pad); i ? ctx.lineTo(u(t[i]), y) : ctx.moveTo(u(t[i]), y); });
  ctx.stroke();
  ctx.beginPath(); ctx.strokeStyle = "#000"; ctx.moveTo(u(t[frame]), 0); ctx.lineTo(u(t[frame]), height); ctx.stroke();
}

document.querySelectorAll(".replay").forEach((box) => {
  const data = JSON.parse(box.querySelector("script[type='application/json']").textContent);
  const robot = box.querySelector("canvas.robot"), traces = box.querySelector("canvas.traces");
  const slider = box.querySelector("input[type=range]"), button = box.querySelector("button"), clock = box.querySelector(".clock");
  const frames = (data.base || []).length; // none: the episode never stepped, or its policy could not be rebuilt
  if (!frames) return;
  const view = bounds([...data.target, ...data.joints.flat(), ...data.base.map((b) => [b[0], b[1]])]);
  const margin = 0.08 * Math.max(view.x1 - view.x0, view.y1 - view.y0) + data.base_size;
  Object.assign(view, { x0: view.x0 - margin, x1: view.x1 + margin, y0: view.y0 - margin, y1: view.y1 + margin });
  slider.max = frames - 1;
  let frame = 0, playing = false, last = null;
  const show = (i) => {
    frame = Math.max(0, Math.min(frames - 1, i));
    slider.value = frame; box.dataset.frame = frame;
    clock.textContent = `t = ${data.t[frame].toFixed(2)} s`;
    drawRobot(robot, data, frame, view); drawTraces(traces, data, frame);
  };
  const tick = (now) => {
    if (!playing) return;
    if (last !== null) {
      const target = data.t[frame] + (now - last) / 1000 * data.speed;  // data.speed simulated seconds per second
      let i = frame; while (i < frames - 1 && data.t[i + 1] <= target) i++;
      show(i === frame && frame < frames - 1 ? frame + 1 : i);
    }
    last = now;
    if (frame >= frames - 1) { playing = false; button.textContent = "play"; return; }
    requestAnimationFrame(tick);
  };
  button.addEventListener("click", () => {
    playing = !playing; button.textContent = playing ? "pause" : "play"; last = null;
    if (playing) { if (frame >= frames - 1) show(0); requestAnimationFrame(tick); }
  });
  slider.addEventListener("input", () => show(parseInt(slider.value, 10)));
  show(0);
});
