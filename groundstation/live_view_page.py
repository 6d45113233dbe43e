# ruff: noqa: E501
"""The live view's page (:mod:`groundstation.live_view`): one HTML file, its script inline.

Its own module because its script lines are HTML and JavaScript, not Python: the line length
is left to them. The server fills ``__SCENE__`` (the scene when served, so one drawing needs no
fetch), ``__MAP_PX__`` and ``__COLOURS__``.
"""

__all__ = ["PAGE"]

# The page: no asset of any other origin, so it draws offline. Coordinates: metres east and
# north, projected by the static view box to the MAP_PX square (north up), as ``project``.
PAGE = r"""<!doctype html>
<html><head><meta charset="utf-8"><title>Albatross live view</title>
<style>
body{margin:0;font:13px sans-serif;background:#f4f6f8;color:#111}
#map{position:absolute;left:0;top:0;width:__MAP_PX__px;height:__MAP_PX__px;background:#cfe3f0}
#side{position:absolute;left:__MAP_PX__px;top:0;padding:8px 12px;width:380px}
#phase{font-size:20px;font-weight:bold}
.frame{position:relative;display:inline-block;margin:4px 0}
.frame img{width:360px;display:block}
.box{position:absolute;border:2px solid #ff3030;font-size:10px;color:#ff3030}
</style></head><body>
<svg id="map" xmlns="http://www.w3.org/2000/svg"></svg>
<div id="side"><div id="title"></div><div id="phase"></div><div id="msg"></div>
<div id="conf"></div><div id="counts"></div><div id="legend"></div><div id="frames"></div></div>
<script>
const PX = __MAP_PX__, FW = __COLOURS__;
let scene = __SCENE__;
function P(x, y) { const v = scene.static.view; const k = PX / (v[2] - v[0]);
  return [(x - v[0]) * k, (v[3] - y) * k]; }
function pts(a) { return a.map(p => P(p[0], p[1]).map(c => c.toFixed(1)).join(",")).join(" "); }
function esc(s) { return String(s).replace(/[&<>]/g, c => ({"&":"&amp;","<":"&lt;",">":"&gt;"}[c])); }
function draw() {
  const s = scene.static, out = [];
  if (!s.view) return;
  if (scene.radar) { const b = scene.radar.bounds, a = P(b[0], b[3]), c = P(b[1], b[2]);
    out.push(`<image href="/radar.png?rev=${scene.radar.rev}" x="${a[0]}" y="${a[1]}" ` +
      `width="${c[0]-a[0]}" height="${c[1]-a[1]}" preserveAspectRatio="none" opacity="0.85"/>`); }
  if (s.coast.length) out.push(`<polygon points="${pts(s.coast)}" fill="#d9c9a3" stroke="#8a7a55" opacity="0.8"/>`);
  const z = s.zone;
  out.push(`<polygon points="${pts([[z[0],z[2]],[z[1],z[2]],[z[1],z[3]],[z[0],z[3]]])}" fill="none" stroke="#000" stroke-width="1.5"/>`);
  out.push(`<polyline points="${pts([[z[0],s.split_y],[z[1],s.split_y]])}" stroke="#000" stroke-dasharray="6,4"/>`);
  const r = s.runway, q = P(r[0] - r[2] / 2, r[1] + r[2] / 2), k = PX / (s.view[2] - s.view[0]);
  out.push(`<rect x="${q[0]}" y="${q[1]}" width="${r[2]*k}" height="${r[2]*k}" fill="#666"/>`);
  for (const l of scene.links) out.push(`<polyline points="${pts([[l[0],l[1]],[l[2],l[3]]])}" stroke="#d62728" stroke-opacity="0.35"/>`);
  for (const c of scene.candidates) { const p = P(c.x, c.y);
    out.push(`<circle cx="${p[0]}" cy="${p[1]}" r="${4 + 10 * c.p}" fill="none" stroke="#00bcd4" stroke-width="2"/>`);
    out.push(`<text x="${p[0]+8}" y="${p[1]-6}" font-size="10" fill="#007080">${(100*c.p).toFixed(0)} %</text>`); }
  for (const d of scene.detections) { const p = P(d[0], d[1]);
    out.push(d[2] ? `<circle cx="${p[0]}" cy="${p[1]}" r="3.5" fill="gold" stroke="#000"/>`
                  : `<circle cx="${p[0]}" cy="${p[1]}" r="2" fill="#777"/>`); }
  for (const rl of scene.relays) { const p = P(rl.x, rl.y);
    out.push(`<circle cx="${p[0]}" cy="${p[1]}" r="3.5" fill="#d62728"/>`); }
  scene.vehicles.forEach((v, i) => { const col = FW[i % FW.length];
    if (v.truth.length) out.push(`<polyline points="${pts(v.truth)}" fill="none" stroke="#000" stroke-width="1"/>`);
    if (v.est.length) out.push(`<polyline points="${pts(v.est)}" fill="none" stroke="${col}" stroke-width="1.2" stroke-dasharray="4,3"/>`); });
  scene.vehicles.forEach((v, i) => { const col = FW[i % FW.length];
    const last = v.truth.length ? v.truth[v.truth.length - 1] : v.est[v.est.length - 1];
    if (!last) return; const p = P(last[0], last[1]);
    out.push(`<circle class="vehicle" data-name="${esc(v.name)}" cx="${p[0]}" cy="${p[1]}" r="8" fill="${col}" stroke="#000"/>`);
    out.push(`<text x="${p[0]+11}" y="${p[1]+4}" font-size="13" font-weight="bold">${esc(v.name)}${v.lost ? " (lost)" : ""}</text>`); });
  if (scene.confirmed) { const p = P(scene.confirmed.x, scene.confirmed.y);
    out.push(`<path d="M${p[0]-9},${p[1]}h18M${p[0]},${p[1]-9}v18" stroke="#00a000" stroke-width="5"/>`); }
  document.getElementById("map").innerHTML = out.join("");
  document.getElementById("title").textContent = `${s.name}: t = ${scene.t.toFixed(1)} s` + (scene.ended ? " (mission over)" : "");
  document.getElementById("phase").textContent = "phase: " + scene.phase;
  document.getElementById("msg").textContent = scene.message;
  document.getElementById("conf").textContent = scene.confirmed ?
    `target confirmed at (${scene.confirmed.x.toFixed(0)}, ${scene.confirmed.y.toFixed(0)}) m, t = ${scene.confirmed.t.toFixed(1)} s` : "target not confirmed";
  const se = scene.series || {};
  document.getElementById("counts").textContent = `detections acknowledged: ${se.detections ?? "-"}` +
    ` (${se.target_detections ?? "-"} of type ${s.target_type})`;
  document.getElementById("legend").innerHTML = scene.vehicles.map((v, i) =>
    `<span style="color:${FW[i % FW.length]}">&#9679;</span> ${esc(v.name)}`).join(" &nbsp; ") +
    (scene.vehicles.some(v => v.truth.length) ? " &nbsp; black: truth, dashed: estimate"
                                              : " &nbsp; dashed: each one's own estimate");
  const fr = [];
  for (const [name, f] of Object.entries(scene.frames)) {
    const boxes = f.boxes.map(b => `<div class="box" style="left:${b.x0*100}%;top:${b.y0*100}%;` +
      `width:${(b.x1-b.x0)*100}%;height:${(b.y1-b.y0)*100}%">${esc(b.label)}</div>`).join("");
    fr.push(`<div>${esc(name)}, frame t = ${f.t.toFixed(1)} s</div><div class="frame">` +
            `<img src="/frame/${encodeURIComponent(name)}.jpg?rev=${f.rev}">${boxes}</div>`); }
  document.getElementById("frames").innerHTML = fr.join("");
}
draw();
setInterval(() => fetch("/scene.json").then(r => r.json()).then(s => { scene = s; draw(); })
  .catch(() => {}), 500);
</script></body></html>
"""
