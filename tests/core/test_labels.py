"""Labels and styles from the Bandai-Namco layout's sidecars, wherever the library is opened."""

import json

from mocapsearch.core.labels import ContentLabels, style_labels


def _layout(tmp_path, with_cfg=True):
    base = tmp_path / "bandai"
    (base / "data").mkdir(parents=True)
    if with_cfg:
        (base / "cfg").mkdir()
        (base / "cfg" / "content_label.txt").write_text("dataset-2_walk\ndataset-2_run\n")
        (base / "cfg" / "style_label.txt").write_text("normal\nelderly\n")
    for name, content, style in (("a.bvh", 0, 1), ("b.bvh", 1, 0)):
        (base / "data" / name).write_text("")
        (base / "data" / name.replace(".bvh", ".json")).write_text(json.dumps({"content": content, "style": style}))
    return base


def test_a_library_opened_at_its_data_folder_finds_the_cfg_beside_it(tmp_path):
    """evaluate .../bandai-namco-2/data found no style names one folder up: it fell back to the
    shipped parameters and printed training figures (mAP 1.000), and --protocol loso said the
    clips had no sidecar style."""
    base = _layout(tmp_path)
    for root, rel in ((base, ["data/a.bvh", "data/b.bvh"]), (base / "data", ["a.bvh", "b.bvh"])):
        assert style_labels(str(root), rel) == ["elderly", "normal"]
        labels = ContentLabels(str(root))
        assert [labels.label(str(root / r)) for r in rel] == ["walk", "run"]
    # No higher than the folder above the library's.
    assert ContentLabels(str(base / "data" / "deeper")).label(str(base / "data" / "a.bvh")) == ""


def test_style_numbers_with_no_names_still_tell_the_styles_apart(tmp_path):
    base = _layout(tmp_path, with_cfg=False)
    assert style_labels(str(base / "data"), ["a.bvh", "b.bvh"]) == ["style 1", "style 0"]
    assert ContentLabels(str(base / "data")).label(str(base / "data" / "a.bvh")) == ""  # (labels: the name's)
