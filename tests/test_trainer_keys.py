"""`trainer keys --out DIR [--name NAME]` and `--signing-key FILE`: the key pair signed actors use
(NAME.key PKCS8 PEM 0600, never overwritten; NAME.pub), and a key file the trainer cannot sign
with refused in one line, exit 2, before anything runs. Signing itself, between real processes,
is tests/test_signed_actors.py's."""

from __future__ import annotations

import os
import stat

import pytest

from ddpg_ros.signing import load_signing_key, load_trusted_keys


def _one_error_line(result) -> str:
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("trainer: error:")]
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_keys_writes_a_pair_the_trainer_signs_with_and_policy_node_trusts(trainer, tmp_path):
    result = trainer("keys", "--out", str(tmp_path / "keys"), "--name", "lab")
    assert result.returncode == 0, result.stderr
    key_path, pub_path = tmp_path / "keys" / "lab.key", tmp_path / "keys" / "lab.pub"
    assert stat.S_IMODE(os.stat(key_path).st_mode) == 0o600
    assert key_path.read_text().startswith("-----BEGIN PRIVATE KEY-----")   # PKCS8
    assert pub_path.read_text().startswith("-----BEGIN PUBLIC KEY-----")    # SubjectPublicKeyInfo
    key_id = load_signing_key(key_path).key_id
    assert list(load_trusted_keys([str(pub_path)])) == [key_id]
    assert f"key id {key_id}" in result.stdout and f"--signing-key {key_path}" in result.stdout
    assert f"trusted_keys:=\"['{pub_path}']\"" in result.stdout
    # The default name is learner's.
    assert trainer("keys", "--out", str(tmp_path / "keys")).returncode == 0
    assert (tmp_path / "keys" / "learner.key").is_file() and (tmp_path / "keys" / "learner.pub").is_file()


def test_keys_never_overwrites_and_bad_places_are_one_line_and_exit_2(trainer, tmp_path):
    assert trainer("keys", "--out", str(tmp_path)).returncode == 0
    before = (tmp_path / "learner.key").read_bytes(), (tmp_path / "learner.pub").read_bytes()
    assert "exists; not overwriting a key" in _one_error_line(trainer("keys", "--out", str(tmp_path)))
    assert ((tmp_path / "learner.key").read_bytes(), (tmp_path / "learner.pub").read_bytes()) == before
    (tmp_path / "only.pub").write_text("a public key someone copied here")
    assert "only.pub exists" in _one_error_line(trainer("keys", "--out", str(tmp_path), "--name", "only"))
    assert not (tmp_path / "only.key").exists()
    (tmp_path / "a_file").write_text("")
    assert "cannot write a key there" in _one_error_line(trainer("keys", "--out", str(tmp_path / "a_file" / "keys")))
    assert "a file name, without '/'" in _one_error_line(trainer("keys", "--out", str(tmp_path), "--name", "../x"))


@pytest.mark.parametrize("command", [["gym", "--steps", "10"], ["bags", "--watch", "{tmp}/bags", "--env", "Pendulum-v1"]])
def test_a_key_the_trainer_cannot_sign_with_is_one_line_before_anything_runs(trainer, tmp_path, command):
    command = [part.format(tmp=tmp_path) for part in command]
    assert trainer("keys", "--out", str(tmp_path)).returncode == 0
    (tmp_path / "empty.key").write_text("")
    out = tmp_path / "run"
    for key, reason in [(tmp_path / "missing.key", "no such file or directory"),
                        (tmp_path / "learner.pub", "not an unencrypted PEM private key"),  # the public half
                        (tmp_path / "empty.key", "not an unencrypted PEM private key"),
                        ("/dev/zero", "not a regular file"), (tmp_path, "not a regular file (a directory)")]:
        line = _one_error_line(trainer(*command, "--out", str(out), "--publish-actor", "/ddpg_ros/actor",
                                       "--signing-key", str(key)))
        assert line.startswith("trainer: error: argument --signing-key: signing key") and reason in line, line
    line = _one_error_line(trainer(*command, "--out", str(out), "--signing-key", str(tmp_path / "learner.key")))
    assert "--signing-key signs what --publish-actor publishes" in line
    assert not out.exists()
