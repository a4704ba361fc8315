"""shared.mavlink_signing: the one key derivation the simulator and the vehicle share."""

import hashlib

import pytest

from corobot.shared.errors import ConfigError
from corobot.shared.mavlink_signing import signing_key_bytes


def test_hex_key_is_its_bytes():
    assert signing_key_bytes("ab" * 32) == bytes([0xAB]) * 32


def test_passphrase_is_sha256_like_mavproxy():
    assert signing_key_bytes(" secret ") == hashlib.sha256(b"secret").digest()


def test_64_chars_not_hex_is_a_passphrase():
    text = "z" * 64
    assert signing_key_bytes(text) == hashlib.sha256(text.encode()).digest()


@pytest.mark.parametrize("text", ["", "   "])
def test_blank_key_is_a_config_error(text):
    with pytest.raises(ConfigError, match="signing_key"):
        signing_key_bytes(text)


def test_a_rehearsals_signing_key_file_is_a_passphrase_mavproxy_derives_alike(tmp_path):
    # MAVProxy's `signing key WORD` takes one word and hashes it with SHA-256; a 64-hex-digit file would
    # be read as raw key bytes by corobot but hashed by MAVProxy, and the two would never match.
    import argparse

    from corobot.sim.rehearsal.rehearse import add_security

    args = argparse.Namespace(insecure=False, no_signing=False)
    argvs = {"sim": [], "vehicle": [], "topside": []}
    add_security(args, tmp_path, argvs)  # adds the flags the processes get to argvs
    word = (tmp_path / "mavlink-signing.key").read_text().strip()
    assert len(word.split()) == 1 and len(word) != 64 and not word.startswith("-")
    assert "--signing-key" not in argvs["sim"] + argvs["vehicle"]  # never on a command line
    from corobot.shared.cli_support import signing_key_from_args

    for name in ("sim", "vehicle"):
        path = argvs[name][argvs[name].index("--signing-key-file") + 1]
        given = signing_key_from_args(argparse.Namespace(signing_key=None, signing_key_file=path), environ={})
        assert signing_key_bytes(given) == hashlib.sha256(word.encode()).digest()
        assert word not in " ".join(argvs[name])


def test_the_signing_key_comes_from_a_file_or_the_environment_never_the_command_line(tmp_path):
    import argparse

    from corobot.shared.cli_support import SIGNING_KEY_ENV, signing_key_from_args
    from corobot.shared.errors import ConfigError

    def ns(key=None, path=None):
        return argparse.Namespace(signing_key=key, signing_key_file=path)

    with pytest.raises(ConfigError, match="readable by every local user"):
        signing_key_from_args(ns(key="CorobotSigning1"), environ={})
    assert signing_key_from_args(ns(), environ={SIGNING_KEY_ENV: " word "}) == "word"
    assert signing_key_from_args(ns(), environ={}) is None
    f = tmp_path / "sign.key"
    f.write_text("CorobotSigning1\n")
    f.chmod(0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        signing_key_from_args(ns(path=str(f)), environ={})
    f.chmod(0o600)
    assert signing_key_from_args(ns(path=str(f)), environ={}) == "CorobotSigning1"
    with pytest.raises(ConfigError, match="not both"):
        signing_key_from_args(ns(path=str(f)), environ={SIGNING_KEY_ENV: "x"})
    with pytest.raises(ConfigError, match="more than 4096 bytes"):
        signing_key_from_args(ns(path="/dev/zero"), environ={})  # bounded: an error at once, not a hang
    with pytest.raises(ConfigError, match="not found"):
        signing_key_from_args(ns(path=str(tmp_path / "none")), environ={})


# -- SignatureGuard: verify before any replay state moves ---------------------------------------

import os  # noqa: E402
import random  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared.mavlink_signing import SignatureGuard, frame_signature  # noqa: E402

KEY = hashlib.sha256(b"corobot guard test").digest()
NOW = 377_000_000_000_00  # 10 us units since 2015 (about 2027)


def signed_heartbeat(key, link_id, timestamp, system=1, component=1):
    """A HEARTBEAT packed and signed by pymavlink itself (the issue's minimal frame when ``key`` is random)."""
    mav = mavlink.MAVLink(None, system, component)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
    return bytes(msg.pack(mav))


def decoder(key, now=NOW):
    mav = mavlink.MAVLink(None, 255, 190)
    mav.signing.secret_key = key
    mav.signing.timestamp = now
    return mav, SignatureGuard(key).install(mav)


def test_pymavlink_signed_frame_matches_the_spec_hash_and_verifies():
    frame = signed_heartbeat(KEY, 3, NOW)
    # independent oracle: the spec's signature, SHA-256(key || frame up to the timestamp)[:6], by hand
    assert frame[-6:] == hashlib.sha256(KEY + frame[:-6]).digest()[:6] == frame_signature(KEY, frame[:-6])
    assert frame[-13] == 3 and int.from_bytes(frame[-12:-6], "little") == NOW
    mav, guard = decoder(KEY)
    assert mav.decode(bytearray(frame)).get_type() == "HEARTBEAT"
    assert guard.accepted == 1 and guard.total_refused == 0


def test_wrong_key_unsigned_and_replayed_frames_are_refused_by_reason():
    mav, guard = decoder(KEY)
    for bad in (signed_heartbeat(os.urandom(32), 0, NOW), signed_heartbeat(KEY, 0, NOW)[:-6] + b"\0" * 6):
        with pytest.raises(mavlink.MAVError, match="signature"):
            mav.decode(bytearray(bad))
    unsigned = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 1, 1))
    with pytest.raises(mavlink.MAVError, match="signature"):
        mav.decode(bytearray(unsigned))
    good = signed_heartbeat(KEY, 0, NOW + 5)
    mav.decode(bytearray(good))
    with pytest.raises(mavlink.MAVError):
        mav.decode(bytearray(good))  # the same frame again
    with pytest.raises(mavlink.MAVError):
        mav.decode(bytearray(signed_heartbeat(KEY, 7, NOW - 61 * 100_000)))  # new stream over a minute behind
    assert guard.refused == {"forged": 2, "unsigned": 1, "replayed": 1, "stale": 1}
    assert "another signing key" in guard.why()


def test_the_issues_forged_timestamp_frames_lock_out_nothing():
    """256 forged HEARTBEATs (random key, timestamp 2**48-2, link ids 0..255): every genuine frame after them
    is still accepted. pymavlink's own check_signature refuses all of them (the oracle for the attack)."""
    rng = random.Random(17)
    forged = [signed_heartbeat(rng.randbytes(32), link, 2**48 - 2) for link in range(256)]
    genuine = [signed_heartbeat(KEY, link, NOW + 100 * i) for i, link in enumerate([0, 1, 0, 255, 0, 1] * 10)]

    mav, guard = decoder(KEY)
    for f in forged:
        with pytest.raises(mavlink.MAVError):
            mav.decode(bytearray(f))
    for g in genuine:
        assert mav.decode(bytearray(g)).get_type() == "HEARTBEAT"
    assert guard.refused["forged"] == 256 and guard.accepted == len(genuine)
    assert mav.signing.timestamp == NOW + 100 * (len(genuine) - 1)  # moved only by verified frames

    plain = mavlink.MAVLink(None, 255, 190)  # pymavlink alone: the attack works
    plain.signing.secret_key, plain.signing.timestamp = KEY, NOW
    for f in forged:
        with pytest.raises(mavlink.MAVError):
            plain.decode(bytearray(f))
    refused = 0
    for g in genuine:
        try:
            plain.decode(bytearray(g))
        except mavlink.MAVError:
            refused += 1
    assert refused == len(genuine)


def test_a_rehearsals_relay_holds_the_mission_key_from_the_file_never_its_bytes(tmp_path):
    # Issue 17: a keyless relay spent the link on a forged-label flood (benchmarks/bench_label_flood.py);
    # rehearse gives the relay the mission key, as a file, like the vehicle and the station.
    import argparse

    from corobot.link.cli import add_arguments as link_arguments
    from corobot.link.cli import config_from_args
    from corobot.sim.rehearsal.rehearse import add_security

    args = argparse.Namespace(insecure=False, no_signing=False)
    link = ["link", "--mission", "m", "--vehicle-connect", "tcp/127.0.0.1:1", "--topside-connect", "tcp/127.0.0.1:2"]
    argvs = {"sim": [], "vehicle": [], "topside": [], "link": link}
    shown = add_security(args, tmp_path, argvs)
    key_file = str(tmp_path / "mission.key")
    for name in ("vehicle", "topside", "link"):
        assert argvs[name][argvs[name].index("--key") + 1] == key_file
        assert shown[name][shown[name].index("--key") + 1] == key_file
    secret = (tmp_path / "mission.key").read_text().strip()
    assert all(secret not in " ".join(a) for a in argvs.values())
    p = argparse.ArgumentParser()
    link_arguments(p)
    assert config_from_args(p.parse_args(argvs["link"][1:])).key_file == key_file
    insecure = {"vehicle": [], "topside": [], "link": []}
    add_security(argparse.Namespace(insecure=True, no_signing=True), tmp_path / "i", insecure)
    assert insecure["link"] == []  # no key to hold
