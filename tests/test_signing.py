"""ddpg_ros.signing: the keys `trainer keys` writes, the bytes a Policy signature covers (the
contract in docs/fleet.md, rebuilt here by hand), and each reason an actor's signature is refused."""

from __future__ import annotations

import hashlib
import os
import stat

import pytest
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from ddpg_ros.signing import (KeyFileError, SignatureRefused, generate_keys, key_id_of, load_public_key,
                              load_signing_key, load_trusted_keys, signed_bytes, verify)

SHA = hashlib.sha256(b"actor bytes").hexdigest()


@pytest.fixture
def keys(tmp_path):
    key_path, pub_path = generate_keys(tmp_path / "keys", "learner")
    return load_signing_key(key_path), load_trusted_keys([str(pub_path)])


def test_keys_are_pem_files_the_private_one_0600_and_never_overwritten(tmp_path):
    key_path, pub_path = generate_keys(tmp_path, "learner")
    assert (key_path.name, pub_path.name) == ("learner.key", "learner.pub")
    assert stat.S_IMODE(os.stat(key_path).st_mode) == 0o600
    assert key_path.read_bytes().startswith(b"-----BEGIN PRIVATE KEY-----")   # PKCS8
    assert pub_path.read_bytes().startswith(b"-----BEGIN PUBLIC KEY-----")    # SubjectPublicKeyInfo
    private = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    assert isinstance(private, Ed25519PrivateKey)
    before = key_path.read_bytes()
    with pytest.raises(KeyFileError, match="exists; not overwriting"):
        generate_keys(tmp_path, "learner")
    assert key_path.read_bytes() == before


def test_the_key_id_and_the_signed_bytes_are_the_contracts(keys):
    signing, trusted = keys
    raw = signing.private_key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    assert signing.key_id == hashlib.sha256(raw).hexdigest()[:16] == key_id_of(signing.private_key.public_key())
    assert list(trusted) == [signing.key_id]
    by_hand = (b"ddpg_ros-policy-v1\x00" + signing.key_id.encode() + b"\x00" + (7).to_bytes(8, "big")
               + b"Pendulum-v1" + b"\x00" + bytes.fromhex(SHA))
    assert signed_bytes(signing.key_id, 7, "Pendulum-v1", SHA) == by_hand
    signature = signing.sign(7, "Pendulum-v1", SHA)
    signing.private_key.public_key().verify(signature, by_hand)  # what any Ed25519 library checks
    verify(trusted, signing.key_id, signature, 7, "Pendulum-v1", SHA)


@pytest.mark.parametrize("change, reason", [
    ({"version": 8}, "bad signature"),
    ({"env_id": "HalfCheetah-v5"}, "bad signature"),
    ({"sha256": hashlib.sha256(b"other").hexdigest()}, "bad signature"),
    ({"signature": b"\x00" * 64}, "bad signature"),
    ({"signature": b"\x01" * 10}, "has 10 bytes"),
    ({"key_id": "0123456789abcdef"}, "not one of trusted_keys"),
    ({"key_id": "\x00" * 300}, "not one of trusted_keys"),
    ({"key_id": "", "signature": b""}, "unsigned"),
    ({"sha256": "not hex"}, "bad signature"),
    ({"version": 2 ** 64}, "bad signature"),
])
def test_each_change_to_a_signed_actor_is_refused_with_its_reason(keys, change, reason):
    signing, trusted = keys
    fields = {"key_id": signing.key_id, "signature": signing.sign(7, "Pendulum-v1", SHA), "version": 7,
              "env_id": "Pendulum-v1", "sha256": SHA, **change}
    with pytest.raises(SignatureRefused, match=reason):
        verify(trusted, **fields)


def test_key_files_of_the_wrong_kind_are_refused_with_one_line(tmp_path, keys):
    key_path, pub_path = generate_keys(tmp_path, "a")
    with pytest.raises(KeyFileError, match="not a PEM public key"):
        load_public_key(key_path)
    with pytest.raises(KeyFileError, match="not an unencrypted PEM private key"):
        load_signing_key(pub_path)
    for hostile in ("/dev/zero", str(tmp_path), "~nosuchuser_ddpg/x.pub", str(tmp_path / "missing.pub")):
        with pytest.raises(KeyFileError) as caught:
            load_public_key(hostile)
        assert "\n" not in str(caught.value) and hostile.split("/")[-1] in str(caught.value)
