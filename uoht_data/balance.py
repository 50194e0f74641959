"""The balance report: what share of an epoch's draws each source, domain and class gets under a sampling recipe.

All shares come from `SamplingIndex.sequence_probabilities`, the same arrays `HybridSampler` draws from, so a
large draw's empirical frequencies converge to them. Expected share of domain d =
Σ_s (w_s / Σw) × (eligible sequences of s in d / eligible sequences of s) when grouping by source.
"""

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uoht_data._toml import read_toml
from uoht_data.domain import DOMAINS
from uoht_data.errors import SamplingError, SpecError
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.sampling import NO_CLASS, Eligibility, GroupBy, build_index, column_codes, group_codes, int_column

if TYPE_CHECKING:  # matplotlib is imported only when plotting
    from matplotlib.figure import Figure

TOP_CLASSES = 10  # classes listed per domain in the report
_WEIGHT_TOKEN = re.compile(r"\s*([^=,\s][^=,]*?)\s*=\s*([^=,\s]+)\s*")  # NAME=NUMBER; class names may hold spaces
_UNDERWATER_COLOUR = "#1f8fb4"
_OPEN_AIR_COLOUR = "#c9c9c9"


@dataclass(frozen=True)
class Recipe:
    """A labelled balance report, with notes on what it could not account for (for side-by-side plots)."""

    label: str
    report: dict
    notes: tuple[str, ...] = ()


def parse_weights(text: str) -> dict[str, float]:
    """`lasot=1,ruod=2` -> {"lasot": 1.0, "ruod": 2.0}; a malformed token is a `SamplingError` naming it."""
    weights: dict[str, float] = {}
    for token in text.split(","):
        match = _WEIGHT_TOKEN.fullmatch(token)
        value = _number(match.group(2)) if match else None
        if match is None or value is None or value < 0:
            raise SamplingError(f"bad weight {token.strip()!r} in {text!r}: expected NAME=NUMBER with NUMBER >= 0, "
                                "e.g. lasot=1,ruod=2")
        name = match.group(1)
        if name in weights:
            raise SamplingError(f"weight for {name!r} given twice in {text!r}")
        weights[name] = value
    return weights


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def balance_report(manifest: Manifest, weights: dict[str, float] | None = None, group_by: GroupBy = "source",
                   eligibility: Eligibility = Eligibility(),  # noqa: B008 - frozen, immutable default
                   top: int = TOP_CLASSES) -> dict:
    """JSON-ready report: {"sources", "domains", "classes", "summary"} of the expected shares per draw."""
    index = build_index(manifest, weights, group_by, eligibility)
    prob = index.sequence_probabilities()
    domain_codes, domain_names = column_codes(manifest, "domain")
    domain_of = {name: domain_codes == code for code, name in enumerate(domain_names)}
    no_rows = np.zeros(len(manifest), dtype=bool)
    under = domain_of.get("underwater", no_rows)
    frames, visible = int_column(manifest, "num_frames"), int_column(manifest, "num_visible")
    eligible = index.eligible
    source_codes, source_names = group_codes(manifest, "source")
    class_codes, class_names = group_codes(manifest, "class")

    def per_source(mask: np.ndarray, values: np.ndarray | None = None) -> np.ndarray:
        chosen = None if values is None else values[mask]
        return np.bincount(source_codes[mask], weights=chosen, minlength=len(source_names))

    everything = np.ones(len(manifest), dtype=bool)
    seqs, elig, uw = per_source(everything), per_source(eligible), per_source(under)
    frame_sum, visible_sum = per_source(everything, frames), per_source(everything, visible)
    share, uw_share = per_source(everything, prob), per_source(under, prob)
    unlabelled = class_codes == class_names.index(NO_CLASS) if NO_CLASS in class_names else no_rows
    labelled = ~unlabelled
    pairs = np.unique(source_codes[labelled] * (len(class_names) + 1) + class_codes[labelled])
    classes_per_source = np.bincount(pairs // (len(class_names) + 1), minlength=len(source_names))
    unlabelled_per_source = per_source(unlabelled)
    weight_of = dict(zip(index.names, index.weights.tolist(), strict=True)) if group_by == "source" else {}
    sources = {}
    for i, name in enumerate(source_names):
        sources[name] = {
            "kind": manifest.info["sources"][name]["kind"], "sequences": int(seqs[i]), "eligible": int(elig[i]),
            "frames": int(frame_sum[i]), "visible_frames": int(visible_sum[i]), "classes": int(classes_per_source[i]),
            "unlabelled_sequences": int(unlabelled_per_source[i]),
            "underwater_sequences": int(uw[i]),
            "weight": weight_of.get(name, 0.0) if group_by == "source" else None,
            "sample_share": float(share[i]),
            "underwater_share": float(uw_share[i] / share[i]) if share[i] > 0 else 0.0,
        }
    domains = {}
    for domain in DOMAINS:
        mask = domain_of.get(domain, no_rows)
        domains[domain] = {"sequences": int(mask.sum()), "eligible": int((mask & eligible).sum()),
                           "frames": int(frames[mask].sum()), "sample_share": float(prob[mask].sum())}
    classes = {domain: _class_balance(prob, domain_of.get(domain, no_rows) & labelled, class_codes, class_names, top)
               | {"unlabelled_share": float(prob[domain_of.get(domain, no_rows) & unlabelled].sum())}
               for domain in DOMAINS}
    ratio = _ratio(domains["open-air"]["sample_share"], domains["underwater"]["sample_share"])
    summary = {"manifest": str(manifest.root), "name": manifest.name, "group_by": group_by,
               "weights": dict(zip(index.names, index.weights.tolist(), strict=True)),
               "eligibility": eligibility.__dict__, "open_air_per_underwater": ratio,
               "headline": _headline(ratio)}
    return {"sources": sources, "domains": domains, "classes": classes, "summary": summary}


def _class_balance(prob: np.ndarray, mask: np.ndarray, codes: np.ndarray, names: list[str], top: int) -> dict:
    """Class shares of the labelled rows in `mask` (one domain): count, effective number exp(H), max/min ratio and
    the top classes; unlabelled rows are not a class and are left out of `mask` by the caller."""
    shares = np.bincount(codes[mask], weights=prob[mask], minlength=len(names))
    total = shares.sum()
    drawn = np.flatnonzero(shares > 0)
    if total <= 0:
        return {"classes": 0, "effective_classes": 0.0, "max_min_ratio": None, "share": 0.0, "top": []}
    within = shares[drawn] / total
    entropy = float(-(within * np.log(within)).sum())
    order = drawn[np.argsort(-shares[drawn], kind="stable")][:top]
    return {
        "classes": len(drawn), "effective_classes": math.exp(entropy),
        "max_min_ratio": float(within.max() / within.min()), "share": float(total),
        "top": [{"class": names[c], "share": float(shares[c]), "domain_share": float(shares[c] / total)}
                for c in order],
    }


def _ratio(open_air: float, underwater: float) -> float | None:
    return open_air / underwater if underwater > 0 else None


def _ratio_text(ratio: float | None) -> str:
    """`open-air : underwater = X : 1`, rounded the same way in the table, the headline and the plot."""
    if ratio is None:
        return "open-air : underwater = 1 : 0"
    text = f"{ratio:.1f}" if ratio >= 1 else f"{ratio:.2g}"
    return f"open-air : underwater = {text} : 1"


def _headline(ratio: float | None) -> str:
    if ratio is None:
        return f"{_ratio_text(ratio)} (expected per epoch; no underwater draws)"
    return f"{_ratio_text(ratio)} (expected per epoch)"


def headline(report: dict) -> str:
    """`open-air : underwater = X : 1 (expected per epoch)` for a report."""
    return report["summary"]["headline"]


def recipe_for(manifest: Manifest, other: str, group_by: GroupBy = "source",
               eligibility: Eligibility = Eligibility(),  # noqa: B008 - frozen, immutable default
               top: int = TOP_CLASSES) -> Recipe:
    """The `--compare` recipe: another manifest folder, a spec TOML re-weighting this manifest, or `NAME=W,...`.

    A spec gives every source of this manifest the spec's weight for that name (a source's name defaults to its
    kind; 0 if the spec lacks it); the spec's sources this manifest does not have cannot be re-weighted and are
    listed in the notes. Roots are not read, so recipes with unset ${VAR} paths compare fine.
    """
    path = Path(other)
    if "=" not in other and not path.exists():
        raise SamplingError(f"--compare {other!r}: no such manifest folder or spec file (or give NAME=W,...)")
    if path.is_dir():
        other_manifest = load_manifest(path)
        return Recipe(other_manifest.name, balance_report(other_manifest, None, group_by, eligibility, top))
    if path.suffix == ".toml" or path.is_file():
        spec_name, spec_weights = spec_weights_of(path)
        weights = {name: spec_weights.get(name, 0.0) for name in manifest.weights}
        notes = []
        missing = [name for name in spec_weights if name not in manifest.weights]
        if missing:
            notes.append(f"in spec {spec_name!r} but not in this manifest (not counted): {', '.join(missing)}")
        unnamed = [name for name in manifest.weights if name not in spec_weights]
        if unnamed:
            notes.append(f"not in spec {spec_name!r} (weight 0): {', '.join(unnamed)}")
        return Recipe(spec_name, balance_report(manifest, weights, group_by, eligibility, top), tuple(notes))
    return Recipe(f"weights {other}", balance_report(manifest, parse_weights(other), group_by, eligibility, top))


def spec_weights_of(path: Path) -> tuple[str, dict[str, float]]:
    """A spec's name and per-source weights, without resolving roots (a recipe may name ${UOHT_DATA} paths)."""
    raw = read_toml(path, SpecError)
    sources = raw.get("sources")
    if not isinstance(sources, list) or not all(isinstance(s, dict) for s in sources):
        raise SpecError("needs [[sources]] tables", path)
    weights: dict[str, float] = {}
    for index, entry in enumerate(sources):
        name = entry.get("name", entry.get("kind"))
        weight = entry.get("weight", 1.0)
        if not isinstance(name, str):
            raise SpecError(f"sources[{index}] needs a 'name' or 'kind'", path)
        if isinstance(weight, bool) or not isinstance(weight, int | float) or weight < 0:
            raise SpecError(f"sources[{index}].weight must be a number >= 0, got {weight!r}", path)
        weights[name] = float(weight)
    return str(raw.get("name", path.stem)), weights


def plot_balance(recipes: list[Recipe], path: str | Path) -> Path:
    """A PNG like the paper's Fig. 4: per recipe, each source's share of an epoch with its underwater part."""
    path = Path(path)
    balance_figure(recipes).savefig(path, dpi=120)
    return path


def balance_figure(recipes: list[Recipe]) -> "Figure":
    """The figure `plot_balance` writes: bars per source, labelled on the table's basis, titled with the ratio."""
    from matplotlib.figure import Figure  # heavy; only the plot needs it (Figure renders with Agg, no pyplot)

    names = list(dict.fromkeys(name for recipe in recipes for name in recipe.report["sources"]))
    widest = max((100 * s["sample_share"] for r in recipes for s in r.report["sources"].values()), default=1.0)
    fig = Figure(figsize=(5.5 * len(recipes), 0.45 * len(names) + 2.2), layout="constrained")
    axes = fig.subplots(1, len(recipes), sharey=True, squeeze=False)[0]
    for ax, recipe in zip(axes, recipes, strict=True):
        sources = recipe.report["sources"]
        total = np.array([100 * sources.get(n, {}).get("sample_share", 0.0) for n in names])
        under = np.array([100 * sources.get(n, {}).get("sample_share", 0.0) * sources.get(n, {}).get(
            "underwater_share", 0.0) for n in names])
        y = np.arange(len(names))
        ax.barh(y, total - under, color=_OPEN_AIR_COLOUR, label="open-air")
        ax.barh(y, under, left=total - under, color=_UNDERWATER_COLOUR, label="underwater")
        for row, name in enumerate(names):
            # the table's basis: a source's share of the epoch, then the underwater part of that source's draws
            uw_of_own = sources.get(name, {}).get("underwater_share", 0.0)
            label = f"{total[row]:.1f}%" + (f" ({100 * uw_of_own:.0f}% of it uw)" if uw_of_own > 0 else "")
            ax.text(total[row], row, " " + label, va="center", fontsize=8)
        ax.set_yticks(y, names)
        ax.set_xlim(0, widest * 1.6)  # room for the labels right of the bars
        ax.set_xlabel("share of an epoch's samples (%)")
        ax.set_title(f"{recipe.label}\n{_ratio_text(recipe.report['summary']['open_air_per_underwater'])}",
                     fontsize=10)
    axes[0].invert_yaxis()  # first source on top; the axes share y, so invert once
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=8)
    return fig


__all__ = ["Recipe", "TOP_CLASSES", "balance_figure", "balance_report", "headline", "parse_weights", "plot_balance",
           "recipe_for"]
