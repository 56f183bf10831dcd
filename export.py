"""Export trained actors for onboard use: the deterministic actor of one aircraft as an ONNX graph or an
AOTInductor package, with the observation layout it expects in the file's metadata.

    python export.py                                              # models/default -> models/default/actor.onnx
    python export.py checkpoint=outputs/train/<run> format=pt2    # a run directory or an actors.pt
    python export.py checkpoint=models/dagger out=/tmp/actor.onnx
    python export.py what=onboard                                 # the whole onboard step -> models/default/onboard.pt2
    python export.py what=onboard rows=1 out=/tmp/one.pt2         # for one aircraft's computer (static shapes)
ONNX needs the export extra (pip install -e ".[export]": onnx, onnxscript, onnxruntime); pt2 needs torch and a
C++ compiler.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from glider_torchrl.checks import ConfigError
from glider_torchrl.cli import SHIPPED, exit_on_user_error
from glider_torchrl.config import check_argv, register

register()


@hydra.main(version_base=None, config_path="conf", config_name="export")
def main(cfg: DictConfig) -> None:
    with exit_on_user_error():
        ec = OmegaConf.to_object(cfg).validate()
        from glider_torchrl.deploy.export import export_actor, read_metadata
        from glider_torchrl.deploy.step import export_onboard
        from glider_torchrl.rl.checkpoint import load_actors

        source = Path(ec.checkpoint) if ec.checkpoint else SHIPPED
        load_actors(source)  # a missing, corrupt or foreign checkpoint is named before the format's needs
        if ec.format == "onnx":
            try:
                import onnx  # noqa: E401, F401
                import onnxscript  # noqa: F401
            except ImportError as e:
                raise ConfigError(
                    f'format=onnx needs the export extra ({e.name} is missing): pip install -e ".[export]"'
                ) from e
        if ec.what == "onboard":
            out = export_onboard(source, ec.out, ec.rows)
            print(f"exported the onboard step (conflict map, actor, planner switch, geofence): {out}")
            return
        out = export_actor(source, ec.format, ec.out)
    print(f"exported the actor ({read_metadata(out)['rows']}): {out}")


if __name__ == "__main__":
    check_argv()
    main()
