// The six DOFs, their sign conventions (docs/design.md, "The six DOFs and their signs") and the
// sliders' steps; their bounds are set from the server's GET /api/limits (limits.js).

export const DOF_LABELS = {
  thumb_flex: { title: "Thumb flexion", pos: "flexion", neg: "extension" },
  thumb_abd: { title: "Thumb abduction", pos: "abduction", neg: "adduction" },
  index_flex: { title: "Index flexion", pos: "flexion", neg: "extension" },
  middle_flex: { title: "Middle flexion (ring, little follow)", pos: "flexion", neg: "extension" },
  wrist_flex: { title: "Wrist flexion", pos: "flexion", neg: "extension" },
  wrist_pron: { title: "Wrist pronation", pos: "pronation", neg: "supination" },
};

export function dofLabel(name) {
  return DOF_LABELS[name] || { title: name, pos: "positive", neg: "negative" };
}

// min and max are the server's (loadLimits fills them in before any slider is made).
export const BOUNDS = {
  threshold: { min: NaN, max: NaN, step: 0.01, digits: 2 },
  gain: { min: NaN, max: NaN, step: 0.05, digits: 2 },
};

export const DIRECTIONS = ["pos", "neg"];
export const FIELDS = ["threshold", "gain"];

/** Read thresholds/gains given as (D, 2) arrays [pos, neg] or as [{pos, neg}] into {pos, neg} objects. */
export function pairAt(value, d) {
  const row = Array.isArray(value) ? value[d] : value && value[d];
  if (Array.isArray(row)) return { pos: Number(row[0]), neg: Number(row[1]) };
  if (row && typeof row === "object") return { pos: Number(row.pos), neg: Number(row.neg) };
  return { pos: NaN, neg: NaN };
}

/** True when a point's thresholds and gains are the ones in `params` (to 1e-6). */
export function sameParameters(params, thresholds, gains) {
  if (!params || !params.dofs) return false;
  return params.dofs.every((dof, d) => {
    const t = pairAt(thresholds, d);
    const g = pairAt(gains, d);
    return DIRECTIONS.every(
      (dir) => Math.abs(t[dir] - dof.threshold[dir]) < 1e-6 && Math.abs(g[dir] - dof.gain[dir]) < 1e-6,
    );
  });
}
