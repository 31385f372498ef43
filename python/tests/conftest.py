"""Shared helpers: the GPU (a test that needs an adapter fails in CI without one, and skips
elsewhere saying so) and the command-line binary to compare against."""

import os
import pathlib

import pytest

import smc_servo

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def gpu():
    """Skip (or, with CI=true, fail) when no adapter can be opened."""
    try:
        r = smc_servo.Renderer("paper")
    except RuntimeError as e:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI has no GPU adapter: {e}")
        pytest.skip(f"SKIPPED: no GPU adapter ({e})")
    r.close()
    return True


@pytest.fixture(scope="session")
def cli():
    """The smc-servo binary to compare against: $SMC_SERVO, else target/release/smc-servo.
    Never built here (that took minutes, silently): without it the tests that compare with the
    command line fail (CI) or skip, saying how to get it."""
    exe = os.environ.get("SMC_SERVO") or str(ROOT / "target" / "release" / "smc-servo")
    if not os.path.exists(exe):
        how = f"no smc-servo binary at {exe}: run `cargo build --release` in {ROOT} or set SMC_SERVO=/path/to/smc-servo"
        if os.environ.get("CI") == "true":
            pytest.fail(how)
        pytest.skip("SKIPPED: " + how)
    return exe
