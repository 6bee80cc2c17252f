"""Write or read an RLDS dataset with ``tensorflow_datasets``: run in ``.venv-rlds`` (TensorFlow is not in
the project's environment), by ``vla/data/rlds.py``. Standalone: numpy, tensorflow and
tensorflow_datasets only.

``write STAGED OUT NAME``: STAGED holds ``episodes.json`` (instruction, source, image size, fps) and one
``episode_NNNNNN.npz`` per episode (image, wrist_image (N, H, W, 3) uint8; state, action (N, 7)
float32), as ``rlds.py`` staged them. OUT gets the TFDS dataset ``NAME/1.0.0`` in the RLDS layout that
OpenVLA's and OpenVLA-OFT's fine-tuning reads (the ``steps`` of each episode with ``observation/image``,
``observation/wrist_image``, ``observation/state``, ``action``, ``language_instruction``, ``is_first``,
``is_last``, ``is_terminal``, ``reward``, ``discount``; ``episode_metadata/file_path``).

``read DIR``: loads DIR with ``tfds.builder_from_directory`` and prints one JSON line: the episodes, their
step counts, shapes and dtypes, the instructions, the first and last flags, and the sums of the actions
and states (to compare with the source).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import tensorflow_datasets as tfds

VERSION = "1.0.0"


def _builder_class(dataset_name: str, staged: Path, meta: dict):
    height, width = meta["height"], meta["width"]

    class RldsDataset(tfds.core.GeneratorBasedBuilder):
        name = dataset_name
        VERSION = tfds.core.Version(VERSION)

        def _info(self) -> tfds.core.DatasetInfo:
            image = tfds.features.Image(shape=(height, width, 3), dtype=np.uint8, encoding_format="jpeg")
            return tfds.core.DatasetInfo(
                builder=self, description=meta["description"],
                features=tfds.features.FeaturesDict({
                    "steps": tfds.features.Dataset({
                        "observation": tfds.features.FeaturesDict({
                            "image": image,
                            "wrist_image": image,
                            "state": tfds.features.Tensor(shape=(7,), dtype=np.float32),
                        }),
                        "action": tfds.features.Tensor(shape=(7,), dtype=np.float32),
                        "discount": tfds.features.Scalar(dtype=np.float32),
                        "reward": tfds.features.Scalar(dtype=np.float32),
                        "is_first": tfds.features.Scalar(dtype=np.bool_),
                        "is_last": tfds.features.Scalar(dtype=np.bool_),
                        "is_terminal": tfds.features.Scalar(dtype=np.bool_),
                        "language_instruction": tfds.features.Text(),
                    }),
                    "episode_metadata": tfds.features.FeaturesDict({"file_path": tfds.features.Text()}),
                }))

        def _split_generators(self, dl_manager):
            return {"train": self._generate_examples()}

        def _generate_examples(self):
            for episode in meta["episodes"]:
                arrays = np.load(staged / episode["file"])
                n = len(arrays["action"])
                steps = [{
                    "observation": {"image": arrays["image"][i], "wrist_image": arrays["wrist_image"][i],
                                    "state": arrays["state"][i]},
                    "action": arrays["action"][i],
                    "discount": 1.0,
                    "reward": float(i == n - 1 and episode["success"]),
                    "is_first": i == 0, "is_last": i == n - 1, "is_terminal": i == n - 1 and episode["success"],
                    "language_instruction": episode["instruction"],
                } for i in range(n)]
                yield episode["file"], {"steps": steps, "episode_metadata": {"file_path": episode["source"]}}

    return RldsDataset


def write(staged: Path, out: Path, name: str) -> dict:
    meta = json.loads((staged / "episodes.json").read_text())
    builder = _builder_class(name, staged, meta)(data_dir=str(out))
    builder.download_and_prepare(download_config=tfds.download.DownloadConfig(
        download_mode=tfds.download.GenerateMode.REUSE_CACHE_IF_EXISTS))
    return {"dataset_dir": str(Path(builder.data_dir)), "episodes": len(meta["episodes"])}


def read(directory: Path) -> dict:
    builder = tfds.builder_from_directory(str(directory))
    episodes = []
    for episode in tfds.as_numpy(builder.as_dataset(split="train")):
        steps = list(episode["steps"])
        first, last = steps[0], steps[-1]
        episodes.append({
            "file_path": episode["episode_metadata"]["file_path"].decode(),
            "steps": len(steps),
            "instruction": first["language_instruction"].decode(),
            "image": [list(first["observation"]["image"].shape), str(first["observation"]["image"].dtype)],
            "wrist_image": [list(first["observation"]["wrist_image"].shape),
                            str(first["observation"]["wrist_image"].dtype)],
            "is_first": [bool(s["is_first"]) for s in (first, last)],
            "is_last": [bool(s["is_last"]) for s in (first, last)],
            "action_sum": float(np.sum([s["action"] for s in steps], dtype=np.float64)),
            "state_sum": float(np.sum([s["observation"]["state"] for s in steps], dtype=np.float64)),
            "image_mean": float(np.mean([s["observation"]["image"].mean() for s in steps])),
        })
    episodes.sort(key=lambda e: e["file_path"])
    return {"name": builder.info.name, "version": str(builder.info.version), "episodes": episodes}


def main(argv: list[str]) -> int:
    if argv[:1] == ["write"] and len(argv) == 4:
        print(json.dumps(write(Path(argv[1]), Path(argv[2]), argv[3])))
    elif argv[:1] == ["read"] and len(argv) == 2:
        print(json.dumps(read(Path(argv[1]))))
    else:
        print(__doc__, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
