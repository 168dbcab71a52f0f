"""One `drake-cath plan` builds its world once: every YAML it needs is read once, and the
mesh is loaded and checked once."""

import collections
from pathlib import Path

from conftest import straight_up_scenario

from drake_cath import cli
from drake_cath.anatomy import anatomy as anatomy_module
from drake_cath.core import config
from drake_cath.core.paths import TOOLS_DIR


def test_a_plan_reads_each_yaml_and_loads_the_mesh_once(tmp_path, monkeypatch):
    reads = collections.Counter()
    meshes = collections.Counter()
    read_yaml, load_mesh = config.yaml_load_typed, anatomy_module.mesh_io.load_mesh

    def counting_read(*, schema, filename, **kwargs):
        reads[Path(filename).resolve()] += 1
        return read_yaml(schema=schema, filename=filename, **kwargs)

    def counting_load(path, *args, **kwargs):
        meshes[Path(path).resolve()] += 1
        return load_mesh(path, *args, **kwargs)

    monkeypatch.setattr(config, "yaml_load_typed", counting_read)
    monkeypatch.setattr(anatomy_module.mesh_io, "load_mesh", counting_load)
    scenario = tmp_path / "straight_up.yaml"
    scenario.write_text(straight_up_scenario())
    code = cli.main(["plan", "--scenario", str(scenario), "--out", str(tmp_path / "out"),
                     "--no-viz", "--verify-with", "none", "--check-with", "snopt"])
    assert code == 0
    tools = {TOOLS_DIR / "radifocus_glidewire_035.yaml", TOOLS_DIR / "glidecath_5f.yaml"}
    anatomy_yaml = Path(anatomy_module.__file__).resolve().parents[2] / "models" / "anatomy" \
        / "arch_type1.yaml"
    assert tools | {anatomy_yaml, scenario.resolve()} <= set(reads), reads
    assert all(n == 1 for n in reads.values()), reads
    assert len(meshes) == 1 and all(n == 1 for n in meshes.values()), meshes
