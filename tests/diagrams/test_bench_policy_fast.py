"""`dvrk-sf bench policy --fast`: its options are checked before any work, its arithmetic helper counts the ψ pass
as `PsiValuePass` runs it, and a student file that is not the checkpoint's is refused by name."""

from __future__ import annotations

import torch

from diagrams.benchmarks.policy_fast import FAST_SETTINGS, psi_multiply_adds
from diagrams.cli import main
from sf_policy.networks import ModuleShape


def test_fast_options_are_refused_without_fast(capsys):
    assert main(["bench", "policy", "--checkpoint", "x.pt"]) == 2
    assert "--checkpoint and --transitions go with --fast" in capsys.readouterr().out
    assert main(["bench", "policy", "--fast", "--transitions", "t.npz"]) == 2
    assert "--transitions needs --checkpoint" in capsys.readouterr().out


def test_arithmetic_of_the_full_and_the_student_pass():
    shape = ModuleShape(3, 3)  # Table 3: ψ hidden (256, 256, 256)
    assert psi_multiply_adds(shape) == 3 * 256 + 256 * 256 * 2 + 256  # 132,096 per candidate and module
    assert psi_multiply_adds(shape, (128,)) == 3 * 128 + 128
    assert ("student", 256) in FAST_SETTINGS and ("float32", 256) in FAST_SETTINGS


def test_a_student_file_of_other_modules_beside_the_checkpoint_is_refused(tmp_path, capsys):
    from sf_policy.adl import Representation, builtin_dataset
    from sf_policy.checkpoint import Checkpoint, save_checkpoint
    from sf_policy.distill import PsiStudent, save_student, student_path
    from sf_policy.networks import ModuleBank
    from sf_policy.task_spec import ILLUSTRATIVE_SPECS

    spec = ILLUSTRATIVE_SPECS["psm"]
    shape = ModuleShape(spec.observation_dim, spec.action_dim, psi_hidden=(16, 16, 16), phi_hidden=(8,))
    bank = ModuleBank(shape, ["a", "b"], seed=0)
    representation = Representation().fit(builtin_dataset(0, trials_per_activity=2).all_trials(), spec)
    checkpoint = Checkpoint(
        shape=shape,
        activities=["a", "b"],
        bank_state=bank.state_dict(),
        representation=representation.to_dict(),
        task_spec={k: getattr(spec, k) for k in spec.__dataclass_fields__},
    )
    path = save_checkpoint(checkpoint, tmp_path / "sf-modules.pt")
    import dataclasses

    stranger = PsiStudent(dataclasses.replace(shape, psi_hidden=(8,)), ["a", "b"], teacher_psi_sha256="0" * 64)
    save_student(stranger, student_path(path))
    payload = torch.load(student_path(path), weights_only=True)
    payload["student_state"] = {k: v for k, v in payload["student_state"].items() if k != "weights.0"}
    torch.save(payload, student_path(path))  # corrupted: its checksum no longer matches
    code = main(["bench", "policy", "--modules", "1", "--candidates", "8", "--precisions", "float32",
                 "--repeats", "1", "--budget-s", "0.01", "--fast", "--checkpoint", str(path),
                 "--transitions", str(tmp_path / "none.npz")])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 2 and "sf-modules.pt.student.pt: field 'sha256'" in out
