"""ONNX export of the deterministic policy (and value), checked with onnxruntime."""

from __future__ import annotations

import json
import pathlib
import tempfile
from typing import Any

import numpy as np

from bottlefarm.deploy import verify


def _module(model):
    import torch

    policy = model.policy
    low = torch.as_tensor(model.action_space.low)
    high = torch.as_tensor(model.action_space.high)

    class Deterministic(torch.nn.Module):
        """obs [B, O] -> (action [B, A] clipped to the box as SB3's predict, value [B, 1])."""

        def __init__(self):
            super().__init__()
            self.policy = policy

        def forward(self, obs):
            features = self.policy.extract_features(obs, self.policy.pi_features_extractor)
            latent_pi = self.policy.mlp_extractor.forward_actor(features)
            latent_vf = self.policy.mlp_extractor.forward_critic(features)
            action = torch.clamp(self.policy.action_net(latent_pi), low, high)
            return action, self.policy.value_net(latent_vf)

    return Deterministic().eval()


def export(model, out: str | pathlib.Path, metadata: dict[str, Any], n_check: int = 10_000) -> None:
    """Write `out` (.onnx) atomically after checking onnxruntime against SB3 on `n_check` random
    observations, within `verify.TOLERANCE` (1e-5; relative for values of magnitude > 1)."""
    import onnx
    import onnxruntime as ort
    import torch

    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    module = _module(model)
    obs_size = model.observation_space.shape[0]
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        path = pathlib.Path(tmp) / "policy.onnx"
        torch.onnx.export(
            module, (torch.zeros(1, obs_size),), str(path), input_names=["obs"],
            output_names=["action", "value"],
            dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}, "value": {0: "batch"}},
            dynamo=False,
        )
        proto = onnx.load(str(path))
        entry = proto.metadata_props.add()
        entry.key, entry.value = "bottlefarm", json.dumps(metadata)
        onnx.save(proto, str(path))
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        obs = np.random.default_rng(0).uniform(-1.5, 1.5, (n_check, obs_size)).astype(np.float32)
        action, value = sess.run(None, {"obs": obs})
        ref = verify.sb3_outputs(model, obs)
        diffs = verify.max_differences({"action": action, "value": value.reshape(-1)},
                                       {"action": ref["action"], "value": ref["value"]})
        verify.assert_equivalent(diffs, "ONNX export")
        metadata["onnx_max_abs_diff"] = diffs
        entry.value = json.dumps(metadata)  # the file records the check it passed (the graph is unchanged)
        onnx.save(proto, str(path))
        path.replace(out)


def load_metadata(path: str | pathlib.Path) -> dict[str, Any]:
    import onnx

    for prop in onnx.load(str(path)).metadata_props:
        if prop.key == "bottlefarm":
            return json.loads(prop.value)
    return {}
