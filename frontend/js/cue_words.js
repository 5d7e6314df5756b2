// Words for the cue: movement labels ("thumb_flex- index_flex-") and recording phases as the
// clinician and the participant read them (record.js and patient.js).

// The paper's 13 movements (handtune.movements.MOVEMENTS_13), in its order.
export const MOVEMENTS = [
  "thumb_flex+", "thumb_flex-", "index_flex+", "index_flex-", "middle_flex+", "middle_flex-",
  "wrist_flex+", "wrist_flex-", "wrist_pron+", "wrist_pron-", "thumb_abd+", "thumb_abd-",
  "thumb_flex- index_flex-",
];

const WORDS = {
  "thumb_flex+": "thumb flexion", "thumb_flex-": "thumb extension",
  "index_flex+": "index flexion", "index_flex-": "index extension",
  "middle_flex+": "middle flexion", "middle_flex-": "middle extension",
  "wrist_flex+": "wrist flexion", "wrist_flex-": "wrist extension",
  "wrist_pron+": "wrist pronation", "wrist_pron-": "wrist supination",
  "thumb_abd+": "thumb abduction", "thumb_abd-": "thumb adduction",
};

const PHASE_WORDS = {
  settling: "getting ready", rest: "rest", ramp: "move", hold: "hold", return: "return",
  final: "rest", paused: "paused", saving: "saving", done: "done",
};

/** "thumb_flex- index_flex-" -> "thumb extension + index extension" */
export function movementWords(label) {
  if (!label) return "";
  return label.split(" ").map((part) => WORDS[part] || part).join(" + ");
}

export const phaseWords = (phase) => PHASE_WORDS[phase] || phase || "";
