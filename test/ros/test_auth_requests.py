"""Signed operator requests (issue 25, "arm/reset"): the request and answer texts against an
independent ``hmac.new`` reference, and the receiving node's checks (tag, target, freshness,
replay), pure (no ROS)."""

from __future__ import annotations

import hashlib
import hmac

from ehs_control.ros.auth import RequestReceiver, RequestSigner

KEY = bytes(range(32))
TARGET = "/plant/request"
NOW = 1_800_000_000 * 10**9


def _reference(kind: str, target: str, *fields: str) -> str:
    """The documented tag: HMAC-SHA256 over NUL-joined kind, target and fields, 16 bytes."""
    text = "\0".join((kind, target, *fields)).encode()
    return hmac.new(KEY, text, hashlib.sha256).digest()[:16].hex()


def test_request_text_carries_the_documented_tag() -> None:
    signer = RequestSigner(KEY, TARGET)
    seq, text = signer.request("arm", stamp_ns=NOW)
    assert seq == 1
    version, op, nonce, seq_s, stamp, tag = text.split(" ")
    assert (version, op, nonce, seq_s, stamp) == ("ehs1", "arm", signer.nonce, "1", str(NOW))
    assert tag == _reference("request", TARGET, "arm", nonce, "1", str(NOW))
    assert signer.request("arm", stamp_ns=NOW)[0] == 2  # numbered on


def test_a_signed_request_is_taken_once_and_its_answer_verifies() -> None:
    signer, node = RequestSigner(KEY, TARGET), RequestReceiver(TARGET, KEY)
    _, text = signer.request("reset", stamp_ns=NOW)
    request = node.take(text, now_ns=NOW + 10**9)
    assert request is not None and request.op == "reset" and request.seq == 1
    answer = node.answer(request, True, "cleared measurement_stale: a b")
    fields = ("reset", signer.nonce, "1", "1", "cleared measurement_stale: a b")
    assert answer.split(" ", 6)[5] == _reference("answer", TARGET, *fields)
    assert signer.answer(answer) == ("reset", 1, True, "cleared measurement_stale: a b")
    assert node.take(text, now_ns=NOW + 2 * 10**9) is None  # the same request again: a replay
    assert node.counters["replayed"] == 1


def test_forged_stale_replayed_and_misdirected_requests_are_refused_and_counted() -> None:
    node = RequestReceiver(TARGET, KEY)
    rogue = RequestSigner(bytes(32), TARGET)  # another key
    assert node.take(rogue.request("arm", stamp_ns=NOW)[1], now_ns=NOW) is None
    elsewhere = RequestSigner(KEY, "/controller/request")  # signed for another node
    assert node.take(elsewhere.request("arm", stamp_ns=NOW)[1], now_ns=NOW) is None
    good = RequestSigner(KEY, TARGET)
    _, old = good.request("arm", stamp_ns=NOW - 11 * 10**9)
    assert node.take(old, now_ns=NOW) is None  # stale: older than REQUEST_FRESH_S
    _, future = good.request("arm", stamp_ns=NOW + 11 * 10**9)
    assert node.take(future, now_ns=NOW) is None
    _, first = good.request("arm", stamp_ns=NOW)
    _, second = good.request("arm", stamp_ns=NOW)
    assert node.take(second, now_ns=NOW) is not None
    assert node.take(first, now_ns=NOW) is None  # a lower number of a known client: replayed
    tampered = second.replace(" arm ", " reset ")
    assert node.take(tampered, now_ns=NOW) is None
    assert node.take("arm", now_ns=NOW) is None
    assert node.counters == {"malformed": 1, "unauthenticated": 3, "stale": 2, "replayed": 1}
    assert node.refused == 7


def test_an_answer_forged_or_for_another_client_is_not_taken() -> None:
    signer, node = RequestSigner(KEY, TARGET), RequestReceiver(TARGET, KEY)
    request = node.take(signer.request("arm", stamp_ns=NOW)[1], now_ns=NOW)
    assert request is not None
    answer = node.answer(request, False, "refused: e-stop")
    assert signer.answer(answer.replace(" 0 ", " 1 ", 1)) is None  # "success" forged
    assert RequestSigner(KEY, TARGET).answer(answer) is None  # another client's nonce
    forged = RequestReceiver(TARGET, bytes(32)).answer(request, True, "armed")
    assert signer.answer(forged) is None


def test_without_a_key_nothing_is_verified() -> None:
    signer, node = RequestSigner(None, TARGET), RequestReceiver(TARGET, None)
    request = node.take(signer.request("arm")[1])
    assert request is not None
    assert signer.answer(node.answer(request, True, "armed")) == ("arm", 1, True, "armed")
