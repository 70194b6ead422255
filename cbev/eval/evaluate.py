"""Evaluation of one (train, test) setting: stage-1 retrieval, C-BEV reranking, pose errors -> result rows.

Everything needed by the paper's tables is computed from one pass: the stage-1 top-K candidates
(K = the largest k of the ablation, capped at the number of references), their BEV scores, and from
those the reranked ranks for each k in `eval.ks`, with and without the stage-1 prior.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from cbev.config import config_hash, pose_temperature, prior_temperature
from cbev.data.dataset import PreparedData, fixed_test_headings
from cbev.eval.metrics import angle_errors, hit_rate, one_percent_k, recall_at_k, rerank_ranks, rerank_scores
from cbev.eval.retrieval import retrieve
from cbev.models.matching import (AerialSpectra, aerial_spectrum, correlate_candidates, match_geometry,
                                  score_volume, template_spectrum, use_native)
from cbev.models.pose import expected_pose, position_errors_m
from cbev.results import data_source, result_frame
from cbev.device import describe, resolve_device
from cbev.inference import bev_maps, embed, load_model

RECALL_KS = (1, 5, 10)


@dataclass(frozen=True)
class Setting:
    """What one evaluation job measures; `dataset`/`split` label its result rows."""

    dataset: str          # result label, e.g. 'vigor' or 'cvusa->cvact'
    split: str            # result label, e.g. 'same'
    benchmark: str        # the test benchmark in the prepared data
    orientation: str      # 'known' | 'unknown'
    variant: str = ""     # '' for the paper's default setup
    aerial_stage1: str = "aerial_stage1"
    aerial_stage2: str = "aerial_stage2"
    pose_only: bool = False  # only the pose on matching pairs (Table 7): no retrieval, no reranking


def evaluation_set(data: PreparedData, setting: Setting,
                   seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(query rows, reference rows, each query's positive as a reference position, test headings) of a
    setting's test split; unknown orientation draws one fixed seeded heading per query."""
    rows = data.split_rows(setting.benchmark, "test")
    refs = data.reference_rows(setting.benchmark, "test")
    local = np.full(len(data.references), -1, dtype=np.int64)
    local[refs] = np.arange(len(refs))
    positives = local[data.queries["pos"].to_numpy()[rows]]
    if (positives < 0).any():
        raise ValueError("a test query's positive is not in the test reference database")
    width = data.arrays["pano"].shape[2]
    headings = (fixed_test_headings(len(rows), width, seed) if setting.orientation == "unknown"
                else np.zeros(len(rows)))
    return rows, refs, positives, headings


# `cbev evaluate --per-query`: one row per test query (ranks count from 1, the top candidate).
PER_QUERY_COLUMNS = ("query", "city", "positive", "rank_baseline", "rank_cbev", "rank_cbev_noprior",
                     "error_m_cbev", "error_m_centre_guess", "error_deg_cbev")


def query_columns(data: PreparedData, rows: np.ndarray, refs: np.ndarray, positives: np.ndarray) -> dict:
    """The per-query table's identifying columns: the panorama's name, its city (VIGOR), its positive."""
    out = {"query": data.queries["name"].to_numpy()[rows],
           "positive": data.references["name"].to_numpy()[refs[positives]]}
    if "city" in data.queries.columns:
        out["city"] = data.queries["city"].to_numpy()[rows]
    return out


def per_query_frame(columns: dict) -> pd.DataFrame:
    """The filled `per_query` of `evaluate` as a table, its columns in `PER_QUERY_COLUMNS` order."""
    return pd.DataFrame({name: columns[name] for name in PER_QUERY_COLUMNS if name in columns})


def matching_device(device: torch.device, n_aerials: int, channels: int, l_A: int, l_B: int, n_t: int,
                    share: float = 0.5) -> torch.device:
    """`device`, or the CPU when the references' matching spectra would take more than `share` of the
    GPU's free memory (the matching then runs in host memory, as on a machine without GPU)."""
    if device.type != "cuda":
        return device
    g = match_geometry(l_A, l_B, n_t)
    need = n_aerials * (channels * l_B * l_B * 4 if g.inner else g.n_freq * channels * 8)
    free, _ = torch.cuda.mem_get_info(device)
    if need > share * free:
        print(f"reranking on the CPU: the references' spectra need {need / 1e9:.1f} GB, more than "
              f"{share:.0%} of the {free / 1e9:.1f} GB free on {device}")
        return torch.device("cpu")
    return device


def aerial_spectra_on(f_aerial: torch.Tensor, l_B: int, n_t: int, device: torch.device,
                      chunk: int | None = None) -> AerialSpectra:
    """Matching spectra of every aerial map (in host memory), on `device`, computed there in chunks of
    `chunk` aerials (default: 4096 off the CPU, all at once on it) written into one preallocated tensor:
    VIGOR's 90,618 references take about 26 GB at the paper's sizes."""
    if chunk is None:
        chunk = len(f_aerial) if device.type == "cpu" else 4096
    if len(f_aerial) <= chunk:
        return aerial_spectrum(f_aerial.to(device), l_B, n_t)
    data = None
    for start in range(0, len(f_aerial), chunk):
        part = aerial_spectrum(f_aerial[start:start + chunk].to(device), l_B, n_t)
        if data is None:
            data = part.data.new_empty((len(f_aerial), *part.data.shape[1:]))
        data[start:start + chunk] = part.data
    return AerialSpectra(data, part.geometry, part.channels)


def evaluate(config: dict, prepared: str | Path, setting: Setting, stage1: str | Path,
             stage2: str | Path | None = None, per_query: dict | None = None) -> pd.DataFrame:
    """Result rows (see cbev.results) of the baseline and, with `stage2`, of C-BEV.

    `per_query`, when given, is filled with one array per column of `PER_QUERY_COLUMNS` that applies
    (ranks of the positive, pose errors), one entry per test query: the rows behind each average.
    """
    device = resolve_device(config["device"])
    ecfg = config["eval"]
    seed = int(config["seed"])
    data = PreparedData.open(prepared)
    rows, refs, positives, headings = evaluation_set(data, setting, seed)
    n_refs = len(refs)
    sink = {} if per_query is None else per_query
    sink.update(query_columns(data, rows, refs, positives))
    convention = config["protocol"]["r1p_convention"]
    k1p = one_percent_k(n_refs, convention)
    out: list[dict] = []

    def add(method: str, metric: str, value: float, variant: str = setting.variant) -> None:
        out.append({"dataset": setting.dataset, "split": setting.split, "orientation": setting.orientation,
                    "method": method, "variant": variant, "metric": metric, "value": round(float(value), 4)})

    def recalls(method: str, ranks: np.ndarray, variant: str = setting.variant) -> None:
        rec = recall_at_k(ranks, RECALL_KS + (k1p,))
        for k in RECALL_KS:
            add(method, f"r{k}", rec[k], variant)
        add(method, "r1p", rec[k1p], variant)

    source = data_source(config, *{d for d in setting.dataset.split("->")})
    chunk = max(1, ecfg["rerank_chunk"])
    if setting.pose_only:
        if stage2 is None:
            raise ValueError("a pose-only evaluation needs a stage-2 model")
        model2, f_aerial, f_bev, mask, match_device = _stage2_maps(stage2, data, setting, rows, refs, headings, device)
        _pose_rows(model2, data, rows, refs, positives, headings, f_aerial, f_bev, mask, add, chunk, match_device,
                   pose_temperature(config), sink)
        return _finish(out, config, source, _where(device, model2, f_aerial, match_device))

    model1 = load_model(stage1, device)
    q_emb = embed(model1, data.arrays["pano"], rows, device, headings=headings, desc="embed queries")
    r_emb = embed(model1, data.arrays[setting.aerial_stage1], refs, device, desc="embed references")
    del model1
    k_max = min(max(list(ecfg["ks"]) + [ecfg["k"], k1p]), n_refs)
    cand, prior, ranks1 = retrieve(q_emb, r_emb, positives, k_max, progress=False)
    recalls("baseline", ranks1.numpy())
    sink["rank_baseline"] = ranks1.numpy() + 1
    semi = None
    if setting.dataset == "vigor":
        ref_local = np.full(len(data.references), -1, dtype=np.int64)
        ref_local[refs] = np.arange(n_refs)
        semi = [" ".join(str(ref_local[int(s)]) for s in str(item).split() if ref_local[int(s)] >= 0)
                for item in data.queries["semi"].to_numpy()[rows]]
        add("baseline", "hit_rate", hit_rate(cand[:, 0], positives, semi))
    if stage2 is None:
        return _finish(out, config, source, _where(device))

    model2, f_aerial, f_bev, mask_dev, match_device = _stage2_maps(stage2, data, setting, rows, refs, headings,
                                                                   device)
    bev = torch.empty(len(rows), k_max)
    # Each aerial's spectrum is computed once and each query's rotated templates once; a candidate
    # costs only the per-frequency channel contraction and the partial inverse FFT.
    spectra = aerial_spectra_on(f_aerial, model2.l_B, model2.n_t, match_device)
    for start in tqdm(range(0, len(rows), chunk), desc="rerank", leave=False):
        sl = slice(start, start + chunk)
        fb = f_bev[sl].to(match_device)
        templates = template_spectrum(fb, mask_dev.expand(len(fb), -1, -1, -1), model2.n_theta,
                                      f_aerial.shape[-1], model2.n_t)
        vol = correlate_candidates(spectra, templates, index=cand[sl].to(match_device)) / model2.temperature
        bev[sl] = torch.logsumexp(vol.flatten(2), dim=2).cpu()
    del spectra
    t_prior = prior_temperature(config, stage1)
    for k in sorted(set(ecfg["ks"]) | {ecfg["k"]}):
        kk = min(k, k_max)
        for use_prior in (True, False):
            final = rerank_scores(prior[:, :kk], bev[:, :kk], use_prior, prior_temperature=t_prior)
            ranks = rerank_ranks(cand[:, :kk], final, torch.as_tensor(positives), ranks1).numpy()
            default = k == ecfg["k"]
            if default:
                sink["rank_cbev" if use_prior else "rank_cbev_noprior"] = ranks + 1
            if default and use_prior:
                recalls("cbev", ranks)
                if semi is not None:
                    top1 = cand[:, :kk].gather(1, final.argmax(1, keepdim=True))
                    add("cbev", "hit_rate", hit_rate(top1, positives, semi))
            if use_prior and not setting.variant:
                recalls("cbev", ranks, f"k{k}")
            if default and not setting.variant:
                recalls("cbev", ranks, "prior" if use_prior else "noprior")
    if setting.dataset == "vigor":
        _pose_rows(model2, data, rows, refs, positives, headings, f_aerial, f_bev, mask_dev, add, chunk,
                   match_device, pose_temperature(config), sink)
    if not setting.variant:
        _name_default_variants(out, config)
    return _finish(out, config, source, _where(device, model2, f_aerial, match_device))


def _stage2_maps(stage2: str | Path, data: PreparedData, setting: Setting, rows: np.ndarray, refs: np.ndarray,
                 headings: np.ndarray, device: torch.device):
    """(model, F_A of the references, F_B of the queries, the BEV mask on the matching device, that device).
    The matching runs where the models ran (the GPU when present); the maps stay in host memory."""
    model2 = load_model(stage2, device)
    f_aerial, _ = bev_maps(model2, data.arrays[setting.aerial_stage2], refs, device, desc="F_A")
    f_bev, mask = bev_maps(model2, data.arrays["pano"], rows, device, headings=headings, desc="F_B")
    match_device = matching_device(device, len(f_aerial), f_aerial.shape[1], f_aerial.shape[-1], model2.l_B,
                                   model2.n_t)
    return model2, f_aerial, f_bev, mask.to(match_device), match_device


def _name_default_variants(out: list[dict], config: dict) -> None:
    """The default C-BEV run is also the ablations' row for its own stride and minimum distance: name it
    so (e.g. 'stride4' on the synthetic config, 'stride8' on the paper's), so a table never shows it in the
    row of a stride or distance it did not use."""
    stride = config["model"]["stage2"]["stride"]
    min_dist = config["train"]["stage2"]["min_distance_m"]
    extra = []
    for row in out:
        if row["method"] != "cbev" or row["variant"]:
            continue
        if row["metric"].startswith("r"):
            extra.append({**row, "variant": f"stride{stride}"})
        elif row["metric"].endswith(("_m", "_deg")) and float(min_dist).is_integer():
            extra.append({**row, "variant": f"mindist{int(min_dist)}"})
    out.extend(extra)


def _pose_rows(model, data, rows, refs, positives, headings, f_aerial, f_bev, mask, add, chunk,
               device: torch.device, temperature: float, sink: dict | None = None) -> None:
    """Pose errors on matching pairs (query vs its positive), and those of a guess at the aerial centre;
    the matching runs on `device`, where `mask` is; the pose is read off at `temperature`; `sink`, when
    given, receives the per-query errors."""
    sink = {} if sink is None else sink
    l_A, stride = f_aerial.shape[-1], data.arrays["aerial_stage2"].shape[1] / f_aerial.shape[-1]
    preds = []
    for start in range(0, len(rows), chunk):
        sl = slice(start, start + chunk)
        fb = f_bev[sl].to(device)
        vol = score_volume(f_aerial[positives[sl]].to(device), fb, mask.expand(len(fb), -1, -1, -1),
                           model.n_theta, model.n_t) / temperature
        preds.append(expected_pose(vol, l_A, model.l_B))
    row = torch.cat([p.row for p in preds]).cpu().numpy()
    col = torch.cat([p.col for p in preds]).cpu().numpy()
    heading = torch.cat([p.heading for p in preds]).cpu().numpy()
    q = data.queries.iloc[rows]
    true_r, true_c = q["cam_row_stage2"].to_numpy(), q["cam_col_stage2"].to_numpy()
    mpp = data.references["m_per_px_stage2"].to_numpy()[refs[positives]]
    err = position_errors_m(row, col, stride, true_r, true_c, mpp)
    centre = data.arrays["aerial_stage2"].shape[1] / 2
    guess = np.hypot(centre - true_r, centre - true_c) * mpp
    for method, e in (("cbev", err), ("centre_guess", guess)):
        add(method, "mean_m", e.mean())
        add(method, "median_m", np.median(e))
    sink.update(error_m_cbev=err, error_m_centre_guess=guess)
    if model.n_theta > 1:
        e = angle_errors(heading, headings)
        add("cbev", "mean_deg", e.mean())
        add("cbev", "median_deg", np.median(e))
        sink["error_deg_cbev"] = e


def _where(device: torch.device, model2=None, f_aerial: torch.Tensor | None = None,
           match_device: torch.device | None = None) -> str:
    """The result rows' `device` provenance: the device and versions, and the path the matching took."""
    where = describe(device)
    if model2 is not None:
        g = match_geometry(f_aerial.shape[-1], model2.l_B, model2.n_t)
        fused = use_native("auto", g, model2.n_theta, f_aerial.dtype, match_device)
        where += f"; matching on {match_device.type}: {'fused CPU kernel' if fused else 'PyTorch path'}"
    return where


def _finish(rows: list[dict], config: dict, source: str, device: str) -> pd.DataFrame:
    return result_frame(rows, r1p_convention=config["protocol"]["r1p_convention"],
                        labels=config["datasets"]["vigor"]["labels"], seed=config["seed"],
                        config_hash=config_hash({k: config[k] for k in ("model", "train", "prepare", "eval")}),
                        data_source=source, flavour=config["flavour"], device=device)
