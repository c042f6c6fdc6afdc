"""Automatic joint-name mapping between skeletons (bpy-free).

`auto_map(source_names, source_parents, target_names, target_parents) -> {source: target}`
maps the joints of one skeleton onto another for the common naming conventions: ZEGGS/BVH
(`Hips`, `Spine2`, `RightForeArm`), Mixamo (`mixamorig:`, `mixamorig7:`), the Rigify meta-rig
(`spine`, `spine.003`, `upper_arm.L`) and generated Rigify rigs (`*_fk`, `ORG-`, `DEF-`),
Bandai (`UpperArm_L`), the UE Mannequin (`pelvis`, `upperarm_l`, `spine_03`) and generic
`.L/.R`, `_l/_r`, `Left/Right` sides.

Four passes: (1) identical names once prefixes are stripped, (2) canonical body parts
(`L.upperarm`, `neck`, ...), (3) the spine chain between the hips and the common ancestor of
both upper arms, matched by relative position along the chain (rigs have 1-5 spine bones), (4) the
neck bones between the neck and the head, the same way.
"""
import re

# preference of duplicate candidates on generated Rigify rigs: FK controls are keyable and drive
# the deform bones; ORG- follow them; DEF- are constrained and only used when nothing else exists.
_PREFIX_RANK = (("", 0), ("org-", 2), ("def-", 3), ("mch-", 9))
_SIDE_PATTERNS = (  # (regex, side, group holding the rest); one-letter sides need a separator
    (re.compile(r"^(.+?)[._\- ]?left$"), "L", 1),
    (re.compile(r"^(.+?)[._\- ]?right$"), "R", 1),
    (re.compile(r"^(.+?)[._\- ]l$"), "L", 1),
    (re.compile(r"^(.+?)[._\- ]r$"), "R", 1),
    (re.compile(r"^left[._\- ]?(.+)$"), "L", 1),
    (re.compile(r"^right[._\- ]?(.+)$"), "R", 1),
    (re.compile(r"^l[._\- ](.+)$"), "L", 1),
    (re.compile(r"^r[._\- ](.+)$"), "R", 1),
)
_PARTS = {
    "clavicle": ("shoulder", "clavicle", "collar", "collarbone", "shldr"),
    "upperarm": ("arm", "upperarm", "uparm", "humerus", "upper_arm", "bicep"),
    "forearm": ("forearm", "lowerarm", "lower_arm", "elbow", "fore_arm", "lowarm"),
    "hand": ("hand", "wrist"),
    "thigh": ("upleg", "upperleg", "thigh", "upper_leg", "femur", "hip"),
    "shin": ("leg", "lowerleg", "lower_leg", "shin", "calf", "knee", "lowleg"),
    "foot": ("foot", "ankle"),
    "toe": ("toe", "toes", "toebase", "ball", "toe_base"),
}
_CENTRE = {
    "hips": ("hips", "pelvis", "hip", "root_hips"),
    "neck": ("neck", "neck_01", "neck0", "neck1st"),
    "head": ("head",),
}
# finger joints 1-3 (proximal to distal; the thumb's 1 is its metacarpal): ZEGGS/Mixamo
# `RightHandIndex1`, Rigify `f_index.01.L` / `thumb.01.L`, UE `index_01_l`
_FINGER = re.compile(r"^(?:f|hand)?(thumb|index|middle|ring|pinky)0?([123])$")
_SPINE = re.compile(r"^(spine|chest|upperchest|upper_chest|lowerback|torso|back|abdomen|"
                    r"spine[._]?\d+|spine_fk(\.\d+)?|tweak_spine(\.\d+)?)$")


def strip_name(name: str) -> tuple[str, int]:
    """Lower-case name without namespace (`mixamorig7:`) and Rigify prefix, and its rank."""
    lower = name.lower().rsplit(":", 1)[-1].rsplit("|", 1)[-1]
    rank = 0
    for prefix, prefix_rank in _PREFIX_RANK:
        if prefix and lower.startswith(prefix):
            lower, rank = lower[len(prefix):], prefix_rank
            break
    if lower.startswith("mixamorig"):
        lower = lower[len("mixamorig"):].lstrip("0123456789_")
    return lower, rank


def _split_side(lower: str) -> tuple[str, str]:
    for pattern, side, group in _SIDE_PATTERNS:
        match = pattern.match(lower)
        if match:
            rest = match.group(group).strip("._- ")
            if rest:
                return side, rest
    return "", lower


def side_of(name: str) -> str:
    """'L', 'R' or '' (a joint on the body's midline: hips, spine, neck, head)."""
    return _split_side(strip_name(name)[0])[0]


def canonical(name: str) -> tuple[str | None, int]:
    """('L.upperarm' | 'L.index1' | 'hips' | 'neck' | 'head' | 'spine' | None, preference rank)."""
    lower, rank = strip_name(name)
    fk = False
    for tag in ("_fk", ".fk", "-fk"):
        if tag in lower:
            lower = lower.replace(tag, "")
            fk = True
    if lower.endswith(("end", "_end", ".end", "end_site", "top", "_leaf", "nub")) and lower not in ("hand",):
        return None, rank
    side, body = _split_side(lower)
    body_key = body.replace(" ", "_")
    compact = body_key.replace("_", "").replace(".", "")
    if side:
        for part, names in _PARTS.items():
            if body_key in names or compact in names:
                return f"{side}.{part}", (0 if fk and rank == 0 else rank)
        finger = _FINGER.match(compact)
        if finger:
            return f"{side}.{finger.group(1)}{finger.group(2)}", rank
        return None, rank
    for part, names in _CENTRE.items():
        if body_key in names or compact in names:
            return part, rank
    if _SPINE.match(body_key):
        return "spine", (0 if fk and rank == 0 else rank)
    return None, rank


def _ancestors(j, parents):
    out = []
    while j >= 0:
        out.append(j)
        j = int(parents[j])
    return out


def _is_rigify_metarig(names):
    lowered = {strip_name(n)[0] for n in names}
    return {"spine", "spine.003", "spine.004", "spine.006"} <= lowered


def _rigify_canonical(name):
    lower, rank = strip_name(name)
    fixed = {"spine": "hips", "spine.004": "neck", "spine.006": "head"}
    if lower in fixed:
        return fixed[lower], rank
    if lower in ("spine.001", "spine.002", "spine.003"):
        return "spine", rank
    if lower in ("spine.005",):
        return None, rank
    if lower in ("torso", "hips", "chest", "neck", "head"):  # generated rig controls, not FK chain
        return None, rank
    return canonical(name)


_RIGIFY_GENERATED = {"torso", "spine_fk.002", "spine_fk.003", "upper_arm_fk.L", "upper_arm_fk.R"}


def is_generated_rigify(names) -> bool:
    """A rig generated by Rigify from the Human meta-rig (FK controls drive the deform bones)."""
    return _RIGIFY_GENERATED <= set(names)


def _generated_rigify_canonical(name):
    if name == "torso":
        return "hips", 0
    if name in ("spine_fk.001", "spine_fk.002", "spine_fk.003"):
        return "spine", 0
    if name in ("neck", "head"):
        return name, 0
    if name.startswith(("ORG-", "DEF-", "MCH-", "tweak_", "VIS_")) or name in ("hips", "chest", "spine_fk"):
        return None, 9
    return canonical(name)


def _labels(names):
    if is_generated_rigify(names):
        return [_generated_rigify_canonical(n) for n in names]
    rigify = _is_rigify_metarig(names)
    return [(_rigify_canonical(n) if rigify else canonical(n)) for n in names]


def _best(indices, labels):
    return min(indices, key=lambda j: labels[j][1]) if indices else None


def _spine_chain(parents, labels, hips, upperarms):
    """Joints strictly between the hips and the common ancestor of both upper arms (inclusive)."""
    if hips is None or len(upperarms) < 2:
        return []
    a, b = (_ancestors(j, parents) for j in upperarms[:2])
    common = next((j for j in a if j in set(b)), None)
    if common is None:
        return []
    chain = []
    j = common
    while j >= 0 and j != hips:
        if labels[j][0] in ("spine", None) and labels[j][0] != "hips":
            if labels[j][0] == "spine" or j == common:
                chain.append(j)
        j = int(parents[j])
    if j != hips:  # the arms do not descend from the hips: no usable chain
        return []
    return chain[::-1]  # root -> top


def _index_by_label(labels):
    table = {}
    for j, (label, _rank) in enumerate(labels):
        if label is not None:
            table.setdefault(label, []).append(j)
    return table


def auto_map(source_names, source_parents, target_names, target_parents) -> dict[str, str]:
    """Map source joints onto target joints: {source_name: target_name}, one-to-one."""
    source_parents = [int(p) for p in source_parents]
    target_parents = [int(p) for p in target_parents]
    mapping: dict[str, str] = {}
    used: set[int] = set()

    # pass 1: same name once namespaces/prefixes are gone (ZEGGS model joints onto a ZEGGS rig)
    target_by_stripped = {}
    for j, name in enumerate(target_names):
        lower, rank = strip_name(name)
        if lower not in target_by_stripped or rank < target_by_stripped[lower][1]:
            target_by_stripped[lower] = (j, rank)
    src_labels = _labels(source_names)
    tgt_labels = _labels(target_names)
    rigify_target = _is_rigify_metarig(target_names) or is_generated_rigify(target_names)
    spine_hits = {}
    for i, name in enumerate(source_names):
        lower, _ = strip_name(name)
        hit = target_by_stripped.get(lower)
        if not hit or hit[0] in used or rigify_target or src_labels[i][0] is None:
            continue
        if src_labels[i][0] == "spine":  # spines count differently: by name only if all match
            spine_hits[name] = hit[0]
            continue
        mapping[name] = target_names[hit[0]]
        used.add(hit[0])
    source_spines = [n for i, n in enumerate(source_names) if src_labels[i][0] == "spine"]
    if source_spines and all(n in spine_hits for n in source_spines):
        for name, j in spine_hits.items():
            mapping[name] = target_names[j]
            used.add(j)

    # pass 2: canonical body parts
    tgt_table = _index_by_label(tgt_labels)
    for i, name in enumerate(source_names):
        label = src_labels[i][0]
        if name in mapping or label is None or label == "spine":
            continue
        j = _best([j for j in tgt_table.get(label, []) if j not in used], tgt_labels)
        if j is not None:
            mapping[name] = target_names[j]
            used.add(j)

    # pass 3: spine chains matched by relative position
    src_table = _index_by_label(src_labels)
    src_hips = _best(src_table.get("hips", []), src_labels)
    tgt_hips = _best(tgt_table.get("hips", []), tgt_labels)
    src_arms = [x for x in (_best(src_table.get(s, []), src_labels) for s in ("L.upperarm", "R.upperarm"))
                if x is not None]
    tgt_arms = [x for x in (_best(tgt_table.get(s, []), tgt_labels) for s in ("L.upperarm", "R.upperarm"))
                if x is not None]
    src_chain = _spine_chain(source_parents, src_labels, src_hips, src_arms)
    tgt_chain = _spine_chain(target_parents, tgt_labels, tgt_hips, tgt_arms)
    if is_generated_rigify(target_names):  # FK controls with MCH/tweak bones between them
        tgt_chain = [target_names.index(n) for n in ("spine_fk.001", "spine_fk.002", "spine_fk.003")
                     if n in target_names]
    # on generated Rigify rigs the chain may contain FK and ORG duplicates: keep the best per position
    tgt_chain = [j for j in tgt_chain if j not in used]
    src_chain_free = [i for i in src_chain if source_names[i] not in mapping]
    if src_chain and tgt_chain and src_chain_free:
        # the tops (common ancestors of the arms) correspond; the rest by relative position
        top_s, top_t = src_chain[-1], tgt_chain[-1]
        if source_names[top_s] not in mapping:
            mapping[source_names[top_s]] = target_names[top_t]
            used.add(top_t)
        _pair_by_position(src_chain[:-1], tgt_chain[:-1], source_names, target_names, mapping, used)

    # pass 4: neck bones between the neck and the head (ZEGGS `Neck1`, UE `neck_02`), by position
    ends = [(_best(src_table.get(p, []), src_labels), _best(tgt_table.get(p, []), tgt_labels)) for p in ("neck", "head")]
    if all(s is not None and t is not None and target_names[t] == mapping.get(source_names[s]) for s, t in ends):
        (src_neck, tgt_neck), (src_head, tgt_head) = ends
        _pair_by_position(_between(source_parents, src_head, src_neck), _between(target_parents, tgt_head, tgt_neck),
                          source_names, target_names, mapping, used)
    return mapping


def _between(parents, joint, ancestor) -> list:
    """Joints strictly between `ancestor` and its descendant `joint`, top first ([] if not a descendant)."""
    chain = _ancestors(int(parents[joint]), parents)
    return chain[:chain.index(ancestor)][::-1] if ancestor in chain else []


def _pair_by_position(source_chain, target_chain, source_names, target_names, mapping, used):
    """Map the free joints of one chain onto another by relative position along it, in order."""
    last = -1
    for k, i in enumerate(source_chain):
        if source_names[i] in mapping or not target_chain:
            continue
        pos = max(int(round((k + 1) / (len(source_chain) + 1) * (len(target_chain) + 1))) - 1, last + 1, 0)
        if pos >= len(target_chain):
            break
        j = target_chain[pos]
        if j in used:
            continue
        mapping[source_names[i]] = target_names[j]
        used.add(j)
        last = pos
