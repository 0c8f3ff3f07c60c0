"""protocol/keys.py: key files as ZeroMQ writes and reads them, with file modes and errors that name the file."""

from __future__ import annotations

import os
import stat

import pytest
import zmq
import zmq.auth

from mrairc_rt.protocol.keys import (KeyFileError, check_z85_key, read_key_pair, read_public_dir, read_public_key,
                                     secret_file_warning, write_key_pair)


def test_written_pair_has_private_secret_and_zmq_reads_it(tmp_path):
    old = os.umask(0)  # whatever the umask, the secret is 0600
    try:
        pub, sec, key = write_key_pair(tmp_path / "k", "alice")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(sec).st_mode) == 0o600 and stat.S_IMODE(os.stat(pub).st_mode) == 0o644
    assert stat.S_IMODE(os.stat(tmp_path / "k").st_mode) == 0o700
    assert not list((tmp_path / "k").glob("*.tmp"))
    zpub, zsec = zmq.auth.load_certificate(sec)  # pyzmq's own reader agrees
    assert zpub.decode() == key and zmq.auth.load_certificate(pub) == (zpub, None)
    assert zmq.curve_public(zsec) == zpub  # the secret belongs to the public key
    assert read_key_pair(sec) == (key, zsec.decode()) and read_public_key(pub) == key == read_public_key(sec)
    assert secret_file_warning(sec) is None
    with pytest.raises(ValueError, match="refusing to overwrite"):
        write_key_pair(tmp_path / "k", "alice")
    _, _, key2 = write_key_pair(tmp_path / "k", "alice", overwrite=True)
    assert key2 != key


def test_zmq_made_certificates_are_read(tmp_path):
    pub, sec = zmq.auth.create_certificates(str(tmp_path), "z")
    p, s = zmq.auth.load_certificate(sec)
    assert read_key_pair(sec) == (p.decode(), s.decode()) and read_public_dir(tmp_path) == {p.decode(): "z"}


@pytest.mark.parametrize("name", ["", ".hidden", "a/b", " x"])
def test_bad_key_names(tmp_path, name):
    with pytest.raises(ValueError, match="key name"):
        write_key_pair(tmp_path, name)


def test_reading_errors_name_the_flag_and_the_file(tmp_path):
    pub, sec, _ = write_key_pair(tmp_path, "bob")
    with pytest.raises(KeyFileError, match=r"--client-key: no such file: .*nope.key_secret"):
        read_key_pair(tmp_path / "nope.key_secret", "--client-key")
    with pytest.raises(KeyFileError, match=r"--client-key: .*bob.key holds no secret key \(that is the public half; "
                                           r"give bob.key_secret\)"):
        read_key_pair(pub, "--client-key")
    with pytest.raises(KeyFileError, match="is a directory"):
        read_public_key(tmp_path, "--server-key")
    junk = tmp_path / "junk"
    junk.write_bytes(os.urandom(200))
    with pytest.raises(KeyFileError, match="--server-key: .*junk holds no public-key line"):
        read_public_key(junk, "--server-key")
    short = tmp_path / "short.key"
    short.write_text('public-key = "abc"\n')
    with pytest.raises(KeyFileError, match="40-character"):
        read_public_key(short)
    big = tmp_path / "big.key"
    big.write_bytes(b"#" * 70000)
    with pytest.raises(KeyFileError, match="not a key file"):
        read_public_key(big)
    os.chmod(sec, 0o640)
    assert "mode 0640" in secret_file_warning(sec)


def test_z85_check():
    k = zmq.curve_keypair()[0]
    assert check_z85_key(k) == k.decode() == check_z85_key(k.decode())
    for bad, why in (("x" * 39, "39 characters"), ("x" * 39 + "~", "not in the Z85 alphabet"), (5, "got int"),
                     (b"\xff" * 40, "non-ASCII")):
        with pytest.raises(ValueError, match=why):
            check_z85_key(bad, "operators[0]")
