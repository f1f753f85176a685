"""probe.checkpoint: content digests of files."""
from probe.checkpoint import file_sha256


def test_file_sha256_hand_value(tmp_path):
    # SHA-256 of b"abc" is ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad (FIPS 180-2).
    path = tmp_path / "f.bin"
    path.write_bytes(b"abc")
    assert file_sha256(path) == "ba7816bf8f01cfea"
