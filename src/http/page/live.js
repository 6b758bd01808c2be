// The live pages of phenoplan: the list of fields (/) and one field (/fields/{id}).
// No build step, no dependency, no request to anywhere but this server. The field page polls
// live.json twice a second with If-None-Match (a 304 when nothing changed) and reloads the
// maps only when the field's version or last plan changed. With an --auth-token the page asks
// for the token once, keeps it in sessionStorage and sends it as an Authorization header.
"use strict";

(() => {
  const TOKEN_KEY = "phenoplan-token";
  const POLL_MS = 500;
  const SVG_NS = "http://www.w3.org/2000/svg";
  let token = sessionStorage.getItem(TOKEN_KEY);
  let waitingForToken = false;

  const $ = (id) => document.getElementById(id);

  function setStatus(text, isError) {
    const el = $("live-status");
    el.textContent = text;
    el.classList.toggle("error", Boolean(isError));
  }

  function now() {
    return new Date().toLocaleTimeString();
  }

  class NeedsToken extends Error {}

  // GET `url` with the token (when there is one) and an optional entity tag to revalidate.
  async function get(url, etag) {
    const headers = {};
    if (token) headers["Authorization"] = "Bearer " + token;
    if (etag) headers["If-None-Match"] = etag;
    const response = await fetch(url, { headers, cache: "no-store", credentials: "omit" });
    if (response.status === 401) {
      askForToken();
      throw new NeedsToken("the server needs a token");
    }
    return response;
  }

  function askForToken() {
    const form = $("login");
    waitingForToken = true;
    form.hidden = false;
    setStatus("waiting for the access token", true);
    $("token").focus();
  }

  function setUpLogin(onToken) {
    const form = $("login");
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      const value = $("token").value.trim();
      if (!value) return;
      token = value;
      sessionStorage.setItem(TOKEN_KEY, value);
      $("token").value = "";
      form.hidden = true;
      waitingForToken = false;
      onToken();
    });
  }

  async function problemText(response) {
    try {
      const problem = await response.json();
      return problem.detail || problem.title || String(response.status);
    } catch (_) {
      return String(response.status);
    }
  }

  function formatNumber(v, digits) {
    if (v === null || v === undefined || !Number.isFinite(v)) return "–";
    const a = Math.abs(v);
    if (a !== 0 && (a >= 1e5 || a < 0.01)) return v.toExponential(2);
    return v.toFixed(digits === undefined ? (a >= 100 ? 0 : a >= 10 ? 1 : 2) : digits);
  }

  function cell(tag, text, cls) {
    const el = document.createElement(tag);
    el.textContent = text;
    if (cls) el.className = cls;
    return el;
  }

  // ---------------------------------------------------------------- the list of fields (/)
  function indexPage() {
    const tbody = document.querySelector("#fields tbody");
    async function refresh() {
      if (waitingForToken) return;
      try {
        const response = await get("/v1/fields");
        if (!response.ok) {
          setStatus("cannot list the fields: " + (await problemText(response)), true);
          return;
        }
        const list = await response.json();
        const rows = list.fields.map((f) => {
          const tr = document.createElement("tr");
          const name = document.createElement("td");
          const link = document.createElement("a");
          link.href = "/fields/" + encodeURIComponent(f.id);
          link.textContent = f.name;
          name.append(link);
          tr.append(
            name,
            cell("td", String(f.plot_count), "num"),
            cell("td", String(f.measurement_count), "num"),
            cell("td", String(f.version), "num"),
            cell("td", f.fitted ? "fitted" : "not fitted"),
            cell("td", f.created_at),
          );
          return tr;
        });
        if (rows.length === 0) {
          const tr = document.createElement("tr");
          const td = cell("td", "no field yet: POST /v1/fields creates one");
          td.colSpan = 6;
          tr.append(td);
          rows.push(tr);
        }
        tbody.replaceChildren(...rows);
        setStatus("live · " + now());
      } catch (error) {
        if (!(error instanceof NeedsToken)) setStatus("server unreachable: " + error.message, true);
      }
    }
    setUpLogin(refresh);
    refresh();
    setInterval(refresh, 3000);
  }

  // ---------------------------------------------------------------- one field (/fields/{id})
  function fieldPage() {
    const id = document.body.dataset.field;
    const feed = "/fields/" + encodeURIComponent(id) + "/live.json";
    const mapUrl = "/v1/fields/" + encodeURIComponent(id) + "/map.svg";
    const panels = Array.from(document.querySelectorAll("select.layer")).map((select) => ({
      select,
      box: $("map-" + select.dataset.panel),
      etag: null,
      query: null,
    }));
    let feedTag = null;
    let summary = null;
    let timer = null;

    async function loadMap(panel) {
      const query = "?layer=" + panel.select.value + "&scale=" + $("scale").value;
      if (query !== panel.query) panel.etag = null;
      const response = await get(mapUrl + query, panel.etag);
      if (response.status === 304) return;
      if (!response.ok) {
        panel.box.textContent = "map unavailable: " + (await problemText(response));
        return;
      }
      const text = await response.text();
      const svg = new DOMParser().parseFromString(text, "image/svg+xml").documentElement;
      if (svg.nodeName !== "svg") {
        panel.box.textContent = "the map could not be read";
        return;
      }
      panel.box.replaceChildren(document.importNode(svg, true));
      panel.box.dataset.version = svg.getAttribute("data-version") || "";
      panel.etag = response.headers.get("ETag");
      panel.query = query;
    }

    async function loadMaps() {
      await Promise.all(panels.map(loadMap));
    }

    function showCounts(s) {
      const unit = s.unit ? " " + s.unit : "";
      document.title = "phenoplan: " + s.name;
      $("field-name").textContent = s.name + (s.unit ? " (" + s.unit + ")" : "");
      $("c-version").textContent = String(s.version);
      $("c-plots").textContent = s.plot_count + (s.holdout_count ? " (" + s.holdout_count + " holdout)" : "");
      $("c-static").textContent = String(s.static_readings);
      $("c-mobile").textContent = String(s.mobile_readings);
      $("c-observed").textContent = String(s.observed_plots);
      $("c-std").textContent = s.fitted ? formatNumber(s.mean_std) + unit : "no model yet";
      $("c-plans").textContent = s.plan_count + " · " + s.fit_count;
    }

    function pose(p) {
      return "[" + p.cell[0] + ", " + p.cell[1] + "] heading " + p.heading;
    }

    function showPlan(s) {
      const box = $("plan");
      const p = s.last_plan;
      if (!p) {
        box.textContent = "no plan yet: POST /v1/fields/{id}/plan computes one";
        return;
      }
      const table = document.createElement("table");
      const rows = [
        ["plan", "#" + p.plan_id + ", computed at version " + p.version + ", " + p.created_at],
        ["strategy", p.strategy + (p.complete ? "" : " (search cut by a limit)")],
        ["length", p.length + " moves"],
        ["robot start", pose(p.start)],
        ["robot end", pose(p.end)],
      ];
      for (const [k, v] of rows) {
        const tr = document.createElement("tr");
        tr.append(cell("th", k), cell("td", v));
        table.append(tr);
      }
      const tr = document.createElement("tr");
      const td = document.createElement("td");
      const list = document.createElement("ol");
      list.className = "visits";
      for (const plot of p.static_plots) list.append(cell("li", plot));
      td.append(list);
      tr.append(cell("th", "static plots, in visit order"), td);
      table.append(tr);
      box.replaceChildren(table);
    }

    function svgElement(name, attributes, text) {
      const el = document.createElementNS(SVG_NS, name);
      for (const [k, v] of Object.entries(attributes)) el.setAttribute(k, String(v));
      if (text !== undefined) el.textContent = text;
      return el;
    }

    // A line chart: every series with its own colour, dash and marker, so none hides another.
    function lineChart(box, title, xLabel, yLabel, points, series) {
      const W = 520, H = 260, L = 60, R = 130, T = 28, B = 42;
      const svg = svgElement("svg", { viewBox: "0 0 " + W + " " + H, width: W, height: H,
        "font-family": "sans-serif", "font-size": 11 });
      svg.append(svgElement("text", { x: L, y: 16, "font-weight": "bold", "font-size": 12 }, title));
      const xs = points.map((p) => p.x);
      const ys = [];
      for (const s of series) for (const p of points) if (Number.isFinite(p[s.key])) ys.push(p[s.key]);
      if (points.length === 0 || ys.length === 0) {
        svg.append(svgElement("text", { x: L, y: T + 40 }, "no data yet"));
        box.replaceChildren(svg);
        return;
      }
      let [x0, x1] = [Math.min(...xs), Math.max(...xs)];
      if (x1 === x0) x1 = x0 + 1;
      let [y0, y1] = [Math.min(0, ...ys), Math.max(...ys)];
      if (y1 === y0) y1 = y0 + 1;
      const px = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
      const py = (y) => H - B - ((y - y0) / (y1 - y0)) * (H - T - B);
      svg.append(svgElement("line", { x1: L, x2: W - R, y1: H - B, y2: H - B, stroke: "#333" }));
      svg.append(svgElement("line", { x1: L, x2: L, y1: T, y2: H - B, stroke: "#333" }));
      // Ticks: integers for integer data (versions, distances, counts), else five even steps.
      const ticks = (lo, hi, integral) => {
        if (!integral) return [0, 1, 2, 3, 4].map((k) => lo + ((hi - lo) * k) / 4);
        const step = Math.max(1, Math.ceil((hi - lo) / 5));
        const out = [];
        for (let v = Math.ceil(lo); v <= hi + 1e-9; v += step) out.push(v);
        return out;
      };
      const integralY = ys.every(Number.isInteger);
      for (const yv of ticks(y0, y1, integralY)) {
        svg.append(svgElement("line", { x1: L, x2: W - R, y1: py(yv), y2: py(yv), stroke: "#eee" }));
        svg.append(svgElement("text", { x: L - 5, y: py(yv) + 4, "text-anchor": "end" },
          integralY ? String(yv) : formatNumber(yv)));
      }
      for (const xv of ticks(x0, x1, xs.every(Number.isInteger))) {
        svg.append(svgElement("text", { x: px(xv), y: H - B + 15, "text-anchor": "middle" },
          Number.isInteger(xv) ? String(xv) : formatNumber(xv)));
      }
      svg.append(svgElement("text", { x: (L + W - R) / 2, y: H - 6, "text-anchor": "middle", fill: "#333" }, xLabel));
      svg.append(svgElement("text", { x: 14, y: (T + H - B) / 2, "text-anchor": "middle", fill: "#333",
        transform: "rotate(-90 14 " + (T + H - B) / 2 + ")" }, yLabel));
      series.forEach((s, i) => {
        const pts = points.filter((p) => Number.isFinite(p[s.key]));
        const line = pts.map((p) => px(p.x).toFixed(1) + "," + py(p[s.key]).toFixed(1)).join(" ");
        svg.append(svgElement("polyline", { points: line, fill: "none", stroke: s.colour,
          "stroke-width": 2, "stroke-dasharray": s.dash || "none" }));
        for (const p of pts) {
          const [cx, cy] = [px(p.x), py(p[s.key])];
          svg.append(s.marker === "square"
            ? svgElement("rect", { x: cx - 3, y: cy - 3, width: 6, height: 6, fill: "#fff", stroke: s.colour, "stroke-width": 1.5 })
            : svgElement("circle", { cx, cy, r: 3, fill: s.colour }));
        }
        const ly = T + 12 + i * 36;
        svg.append(svgElement("line", { x1: W - R + 10, x2: W - R + 34, y1: ly, y2: ly, stroke: s.colour,
          "stroke-width": 2, "stroke-dasharray": s.dash || "none" }));
        svg.append(svgElement("text", { x: W - R + 40, y: ly + 4 }, s.label));
        const lastPoint = pts[pts.length - 1];
        if (lastPoint) {
          svg.append(svgElement("text", { x: W - R + 40, y: ly + 16, fill: "#555" },
            "now " + (Number.isInteger(lastPoint[s.key]) ? String(lastPoint[s.key]) : formatNumber(lastPoint[s.key]))));
        }
      });
      box.replaceChildren(svg);
    }

    function showProgress(s) {
      const axis = $("x-axis").value;
      const points = s.history.map((p) => Object.assign({ x: axis === "distance" ? p.distance : p.version }, p));
      const xLabel = axis === "distance" ? "distance planned (moves, plans seen)" : "field version";
      const unit = s.unit ? " (" + s.unit + ")" : "";
      // The MAE of predictions sent with ground truth shares the std's unit and panel.
      const errors = [{ key: "mean_std", label: "mean std", colour: "#3b528b", marker: "circle" }];
      const withTruth = points.filter((p) => Number.isFinite(p.mae));
      if (withTruth.length > 0) {
        const n = withTruth[withTruth.length - 1].truth_plots;
        errors.push({ key: "mae", label: "MAE, " + n + " plots", colour: "#d95f02", dash: "5 3", marker: "square" });
      }
      lineChart($("chart-std"), withTruth.length > 0 ? "Mean posterior std and MAE" : "Mean posterior std of the field",
        xLabel, (withTruth.length > 0 ? "std, MAE" : "mean std") + unit, points, errors);
      lineChart($("chart-readings"), "Readings", xLabel, "readings", points, [
        { key: "mobile_readings", label: "mobile", colour: "#21918c", marker: "circle" },
        { key: "static_readings", label: "static", colour: "#e7298a", dash: "6 3", marker: "square" },
      ]);
    }

    function render(s) {
      showCounts(s);
      showPlan(s);
      showProgress(s);
    }

    async function poll() {
      clearTimeout(timer);
      if (waitingForToken) return;
      try {
        const response = await get(feed, feedTag);
        if (response.status === 200) {
          summary = await response.json();
          feedTag = response.headers.get("ETag");
          render(summary);
          await loadMaps();
        } else if (response.status === 404) {
          setStatus("no such field (deleted?)", true);
          return;
        } else if (response.status !== 304) {
          setStatus("update failed: " + (await problemText(response)), true);
        }
        if (response.ok || response.status === 304) setStatus("live · version " + (summary ? summary.version : "?") + " · checked " + now());
      } catch (error) {
        if (error instanceof NeedsToken) return;
        setStatus("server unreachable: " + error.message, true);
      }
      timer = setTimeout(poll, POLL_MS);
    }

    for (const panel of panels) {
      panel.select.addEventListener("change", () => loadMap(panel).catch(() => {}));
    }
    $("scale").addEventListener("change", () => loadMaps().catch(() => {}));
    $("x-axis").addEventListener("change", () => summary && showProgress(summary));
    setUpLogin(poll);
    poll();
  }

  if (document.body.dataset.page === "field") fieldPage();
  else indexPage();
})();
