"""clients/keys.py: the client's CurveKeys from files and flags, and `mrairc-rt keys`."""

from __future__ import annotations

import argparse
import json
import os
import stat

import pytest
import zmq

from mrairc_rt.cli import main as cli_main
from mrairc_rt.clients.keys import CurveKeys, add_key_arguments, curve_from_args, load_curve
from mrairc_rt.protocol.keys import KeyFileError, read_key_pair, read_public_key, write_key_pair


def _parse(argv):
    p = argparse.ArgumentParser()
    add_key_arguments(p)
    return p.parse_args(argv)


def test_curve_from_args(tmp_path):
    _, csec, cpub = write_key_pair(tmp_path, "alice")
    spub, _, skey = write_key_pair(tmp_path, "server")
    assert curve_from_args(_parse([])) is None
    k = curve_from_args(_parse(["--client-key", str(csec), "--server-key", str(spub)]))
    assert isinstance(k, CurveKeys) and (k.public, k.server_public) == (cpub, skey)
    assert k.secret == read_key_pair(csec)[1] and k.secret not in repr(k)
    assert dict(k.socket_options()) == {zmq.CURVE_SERVERKEY: skey.encode(), zmq.CURVE_PUBLICKEY: cpub.encode(),
                                        zmq.CURVE_SECRETKEY: k.secret.encode()}
    with pytest.raises(KeyFileError, match="--server-key is missing"):
        curve_from_args(_parse(["--client-key", str(csec)]))
    with pytest.raises(KeyFileError, match="--client-key is missing"):
        curve_from_args(_parse(["--server-key", str(spub)]))
    with pytest.raises(KeyFileError, match="--client-key: .*alice.key holds no secret key"):
        load_curve(tmp_path / "alice.key", spub)
    with pytest.raises(KeyFileError, match="--server-key: no such file"):
        load_curve(csec, tmp_path / "nope.key")


def test_keys_command_makes_pairs_and_role_copies(tmp_path, capsys):
    d = tmp_path / "keys"
    assert cli_main(["keys", "--dir", str(d), "server"]) == 0
    assert cli_main(["keys", "--dir", str(d), "--role", "operator", "--json", "alice", "bob"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [k["name"] for k in out["keys"]] == ["alice", "bob"]
    for k in out["keys"]:
        assert stat.S_IMODE(os.stat(k["secret_file"]).st_mode) == 0o600
        assert read_public_key(k["role_file"]) == k["public_key"] == read_key_pair(k["secret_file"])[0]
    assert sorted(p.name for p in (d / "operators").iterdir()) == ["alice.key", "bob.key"]  # no secret copied
    assert (d / "observers").is_dir()
    assert cli_main(["keys", "--dir", str(d), "alice"]) == 2  # exists: refused, named
    assert "refusing to overwrite" in capsys.readouterr().err
    assert cli_main(["keys", "--dir", str(d), "a", "a"]) == 2
