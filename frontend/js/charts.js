// Plotly (the bundle from the installed plotly wheel, /vendor/plotly.min.js) with the page's
// common layout. All drawing is plotly's; this module only configures it.

export const COLORS = {
  cue: "#111827",
  kf: "#9ca3af",
  mkf: "#2563eb",
  current: "#dc2626",
  raw: "#9ca3af",
  output: "#2563eb",
  command: "#ea580c",
  target: "#16a34a",
};

export function plotly() {
  if (!window.Plotly) throw new Error("The charting library (plotly.js from /vendor/plotly.min.js) did not load.");
  return window.Plotly;
}

export const CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["toImage", "lasso2d", "select2d"] };

export function baseLayout(extra = {}) {
  return {
    margin: { l: 48, r: 12, t: 8, b: 36 },
    font: { family: "system-ui, -apple-system, 'Segoe UI', Roboto, 'DejaVu Sans', sans-serif", size: 12 },
    paper_bgcolor: "rgba(0,0,0,0)",
    plot_bgcolor: "#ffffff",
    legend: { orientation: "h", y: 1.02, yanchor: "bottom", x: 0 },
    ...extra,
  };
}

/**
 * Layout with one row of axes per DOF sharing x (yaxis, yaxis2, ...), each titled with the DOF.
 * @param {string[]} names
 */
export function stackedLayout(names, { yRange = [-1.05, 1.05], xTitle = "time (s)", gap = 0.03, extra = {} } = {}) {
  const n = Math.max(1, names.length);
  const layout = baseLayout({ showlegend: true, ...extra });
  const height = (1 - gap * (n - 1)) / n;
  layout.annotations = [];
  names.forEach((name, i) => {
    const key = i === 0 ? "yaxis" : `yaxis${i + 1}`;
    const top = 1 - i * (height + gap);
    layout[key] = {
      domain: [Math.max(0, top - height), top],
      range: yRange,
      zeroline: true,
      zerolinecolor: "#d1d5db",
      tickvals: [-1, 0, 1],
      fixedrange: true,
    };
    layout.annotations.push({
      text: name, xref: "paper", yref: "paper", x: 0.005, y: top, xanchor: "left", yanchor: "top",
      showarrow: false, font: { size: 11, color: "#374151" }, bgcolor: "rgba(255,255,255,0.7)",
    });
  });
  layout.xaxis = { title: { text: xTitle }, anchor: n > 1 ? `y${n}` : "y" };
  return layout;
}

export const axisRef = (i) => (i === 0 ? "y" : `y${i + 1}`);

export function purge(el) {
  if (window.Plotly && el) window.Plotly.purge(el);
}
