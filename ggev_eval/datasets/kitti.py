"""KITTI 2015 (``data_scene_flow.zip``) and KITTI 2012 (``data_stereo_flow.zip``) stereo, as distributed.

Only the reference frame ``*_10`` of each sequence is a stereo benchmark pair; ids are ``000000_10``.

KITTI 2015 (200 training + 200 testing pairs)::

    training|testing/image_2/NNNNNN_10.png, image_3/NNNNNN_10.png
    training/disp_occ_0/, disp_noc_0/, obj_map/NNNNNN_10.png

Ground truth (devkit ``evaluate_scene_flow``): ``all`` = valid ``disp_occ_0`` pixels (value > 0), ``noc`` =
valid ``disp_noc_0`` pixels, ``fg`` = ``obj_map`` > 0, ``bg`` = ``obj_map`` == 0. Disparities come from
``disp_occ_0`` (on ``noc`` pixels the two maps store the same values; ``deep`` validation checks it).

KITTI 2012 (194 training + 195 testing pairs)::

    training|testing/colored_0/NNNNNN_10.png, colored_1/NNNNNN_10.png
    training/disp_occ/, disp_noc/, disp_refl_occ/, disp_refl_noc/NNNNNN_10.png

Ground truth (devkit ``evaluate_stereo``): ``all`` = valid ``disp_occ``, ``noc`` = valid ``disp_noc``,
``reflective`` = valid ``disp_refl_occ`` pixels. The devkit's reflective non-occluded set
(``disp_refl_noc``) is then ``noc&reflective``: the format defines ``disp_refl_noc`` as ``disp_refl_occ``
restricted to non-occluded pixels, and ``deep`` validation checks that the files agree.

Every region is restricted to ``valid`` so ``occ = all - noc`` is well defined. The maps may sit under the
dataset root or under ``data_scene_flow/`` / ``data_stereo_flow/`` inside it.
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

from ggev_eval.datasets.base import DatasetLayoutError, GroundTruth, Sample
from ggev_eval.datasets.common import LazyMeta, Listing, find_variant, image_size, read_image
from ggev_eval.datasets.descriptor import FileSpec, Reader, SplitLayout

__all__ = ["KITTI2015", "KITTI2012", "load_ground_truth_2015", "load_ground_truth_2012"]

_FRAME = "_10.png"
# The maps each dataset's training split adds to the images, by path key, and how validate checks them.
_GT_FOLDERS = {
    "kitti2015": {"gt": ("disp_occ_0", "png16"), "noc": ("disp_noc_0", "png16"), "obj_map": ("obj_map", "objmap")},
    "kitti2012": {"gt": ("disp_occ", "png16"), "noc": ("disp_noc", "png16"), "reflective": ("disp_refl_occ", "png16"),
                  "reflective_noc": ("disp_refl_noc", "png16")},
}


def _layouts(dataset: str, left: str, right: str, counts: tuple[int, int]) -> dict[str, SplitLayout]:
    """``training|testing/<folder>/<id>.png`` for the images of both splits and the training maps."""
    layouts = {}
    for split, count in zip(("training", "testing"), counts):
        files = {"left": FileSpec(f"{split}/{left}/{{id}}.png", "image"),
                 "right": FileSpec(f"{split}/{right}/{{id}}.png", "image")}
        if split == "training":
            files.update({key: FileSpec(f"{split}/{folder}/{{id}}.png", check)
                          for key, (folder, check) in _GT_FOLDERS[dataset].items()})
        layouts[split] = SplitLayout(files, official_count=count)
    return layouts


def _folder(reader: Reader, split: str, key: str) -> str:
    """The folder of a path key, relative to the split folder (``image_2``)."""
    return Path(reader.layouts[split].files[key].template).parent.name


def _layout_test(reader: Reader):
    folders = {(split, _folder(reader, split, key)) for split, layout in reader.layouts.items() for key in layout.files}

    def test(folder: Path) -> bool:
        return any((folder / split / sub).is_dir() for split, sub in folders)
    return test


def _locate(dataset: str, root: Path) -> tuple[Path, str]:
    reader = _READERS[dataset]
    try:
        return find_variant(dataset, root, [(sub, _layout_test(reader)) for sub in reader.subdirs],
                            f"training|testing/{_folder(reader, 'training', 'left')}/*_10.png")
    except DatasetLayoutError as error:
        other = _READERS["kitti2012" if dataset == "kitti2015" else "kitti2015"]
        other_test = _layout_test(other)
        if any((root / sub).is_dir() and other_test(root / sub) for sub in other.subdirs):
            raise DatasetLayoutError(f"{error}; this looks like {other.name} "
                                     f"(pass it as --root {other.name}=...)") from None
        raise


def _ids(folder: Path) -> set[str]:
    if not folder.is_dir():
        return set()
    return {name[:-4] for name in os.listdir(folder) if name.endswith(_FRAME) and not name.startswith(".")}


def _same_shape(reference_path: Path, reference: np.ndarray, path: Path, array: np.ndarray) -> None:
    from ggev_eval.io import DisparityFormatError

    if array.shape != reference.shape:
        raise DisparityFormatError(path, f"size {array.shape[1]}x{array.shape[0]} differs from "
                                         f"{reference_path.name}'s {reference.shape[1]}x{reference.shape[0]}")


def _read_maps(gt: Path, noc: Path, mask: Path, read_mask: Callable[[Path], np.ndarray]):
    """Both KITTI ground truths: ``disparity, valid`` of the occluded map (``all``), the non-occluded
    map's valid pixels within it (``noc``) and the dataset's third map, read by ``read_mask``, each the
    occluded map's size."""
    from ggev_eval.io import read_kitti_disparity, read_kitti_valid

    disparity, valid = read_kitti_disparity(gt)
    noc_valid = read_kitti_valid(noc)  # only its region: no disparities decoded
    _same_shape(gt, valid, noc, noc_valid)
    third = read_mask(mask)
    _same_shape(gt, valid, mask, third)
    return disparity, valid, noc_valid & valid, third


def load_ground_truth_2015(gt: Path, noc: Path, obj_map: Path) -> GroundTruth:
    """KITTI 2015 ground truth: ``all`` from ``disp_occ_0``, ``noc`` from ``disp_noc_0``, ``fg``/``bg`` from ``obj_map``."""
    from ggev_eval.io import read_obj_map

    disparity, valid, noc_valid, foreground = _read_maps(gt, noc, obj_map, read_obj_map)
    return GroundTruth(disparity=disparity, valid=valid,
                       regions={"noc": noc_valid, "fg": foreground & valid, "bg": ~foreground & valid})


def load_ground_truth_2012(gt: Path, noc: Path, reflective: Path) -> GroundTruth:
    """KITTI 2012 ground truth: ``all`` from ``disp_occ``, ``noc`` from ``disp_noc``, ``reflective`` from ``disp_refl_occ``."""
    from ggev_eval.io import read_reflective_mask

    disparity, valid, noc_valid, reflective_mask = _read_maps(gt, noc, reflective, read_reflective_mask)
    return GroundTruth(disparity=disparity, valid=valid, regions={"noc": noc_valid, "reflective": reflective_mask & valid})


def _compare_maps(name: str, reference: np.ndarray, reference_valid: np.ndarray, other: np.ndarray,
                  other_valid: np.ndarray, problems: list[str]) -> None:
    outside = int((other_valid & ~reference_valid).sum())
    if outside:
        problems.append(f"{outside} valid {name} pixel(s) have no disp_occ ground truth")
    both = other_valid & reference_valid
    differ = int((reference[both] != other[both]).sum())
    if differ:
        problems.append(f"{differ} {name} pixel(s) store a different disparity than disp_occ")


def _deep_check(sample: Sample) -> tuple[list[str], list[str]]:
    """Decode every map and check the relations the devkit relies on."""
    from ggev_eval.io import read_kitti_disparity

    problems: list[str] = []
    warnings: list[str] = []
    try:
        gt = sample.load_gt()  # disp_occ as decoded: gt.disparity and gt.valid
        noc, noc_valid = read_kitti_disparity(sample.paths["noc"])
        _compare_maps("disp_noc", gt.disparity, gt.valid, noc, noc_valid, problems)
        if sample.dataset == "kitti2012":
            refl, refl_valid = read_kitti_disparity(sample.paths["reflective"])
            refl_noc, refl_noc_valid = read_kitti_disparity(sample.paths["reflective_noc"])
            _compare_maps("disp_refl_occ", gt.disparity, gt.valid, refl, refl_valid, problems)
            _compare_maps("disp_refl_noc", gt.disparity, gt.valid, refl_noc, refl_noc_valid, problems)
            derived = gt.regions["noc"] & gt.regions["reflective"]
            mismatch = int((derived != refl_noc_valid).sum())
            if mismatch:
                problems.append(f"disp_refl_noc differs from noc & disp_refl_occ at {mismatch} pixel(s), so the "
                                f"'noc&reflective' region would not be the devkit's reflective non-occluded set")
    except Exception as error:
        return [str(error)], warnings
    if not gt.valid.any():
        problems.append("disp_occ has no valid pixel")
    return problems, warnings


def _scan(dataset: str, root: Path, split: str) -> Listing:
    reader = _READERS[dataset]
    layout = reader.layouts[split]
    dataset_dir, variant = _locate(dataset, root)
    split_dir = dataset_dir / split
    dirs = {key: split_dir / _folder(reader, split, key) for key in layout.files}
    present = {key: _ids(folder) for key, folder in dirs.items()}
    ids = sorted(present["left"] | present.get("gt", set()))
    missing: list[Path] = []
    if not ids:
        missing.append(dirs["left"] / f"*{_FRAME}")
    samples: list[Sample] = []
    for sample_id in ids:
        paths = {key: folder / f"{sample_id}.png" for key, folder in dirs.items()}
        missing.extend(paths[key] for key in dirs if sample_id not in present[key])
        load_gt = None
        if split == "training":
            if dataset == "kitti2015":
                load_gt = partial(load_ground_truth_2015, paths["gt"], paths["noc"], paths["obj_map"])
            else:
                load_gt = partial(load_ground_truth_2012, paths["gt"], paths["noc"], paths["reflective"])
        meta = LazyMeta({"frame": "10"}, {("width", "height"): partial(image_size, paths["left"])})
        samples.append(Sample(id=sample_id, dataset=dataset, split=split, paths=paths, meta=meta,
                              _load_left=partial(read_image, paths["left"]),
                              _load_right=partial(read_image, paths["right"]), _load_gt=load_gt))
    folders = [dirs[key].name for key in layout.files]
    notes = [f"{split}/{folders[0]} + {folders[1]}" + (" with " + ", ".join(folders[2:]) if folders[2:] else "")]
    return Listing(dataset=dataset, split=split, root=root, dataset_dir=dataset_dir, variant=variant,
                   samples=samples, missing=missing, expected_count=layout.official_count,
                   checks={key: spec.check for key, spec in layout.files.items()}, deep_check=_deep_check,
                   notes=notes)


# Folder method: the benchmark's submission layout (disp_0/<id>.png) or the bare name, 16-bit devkit PNGs.
_PREDICTIONS = ("{id}.png", "disp_0/{id}.png")

KITTI2015 = Reader(
    name="kitti2015",
    description="KITTI 2015 stereo: image_2/image_3, disp_occ_0, disp_noc_0, obj_map",
    layouts=_layouts("kitti2015", "image_2", "image_3", (200, 200)),
    aliases=("kitti_2015", "kitti15", "kitti-2015", "data_scene_flow"),
    subdirs=(".", "data_scene_flow", "KITTI2015", "kitti2015", "kitti_2015"),
    ground_truth={"disp_occ": {}},
    regions=("noc", "fg", "bg"),
    predictions=_PREDICTIONS,
    gt_cache_files=("gt", "noc", "obj_map"),  # what load_ground_truth_2015 decodes
    locate_fn=partial(_locate, "kitti2015"),
    scan_fn=partial(_scan, "kitti2015"),
)
KITTI2012 = Reader(
    name="kitti2012",
    description="KITTI 2012 stereo: colored_0/colored_1, disp_occ, disp_noc, disp_refl_*",
    layouts=_layouts("kitti2012", "colored_0", "colored_1", (194, 195)),
    aliases=("kitti_2012", "kitti12", "kitti-2012", "data_stereo_flow"),
    subdirs=(".", "data_stereo_flow", "KITTI2012", "kitti2012", "kitti_2012"),
    ground_truth={"disp_occ": {}},
    regions=("noc", "reflective"),
    predictions=_PREDICTIONS,
    gt_cache_files=("gt", "noc", "reflective"),  # what load_ground_truth_2012 decodes
    locate_fn=partial(_locate, "kitti2012"),
    scan_fn=partial(_scan, "kitti2012"),
)
_READERS = {reader.name: reader for reader in (KITTI2015, KITTI2012)}
