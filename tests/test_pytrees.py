"""pytree_dataclass: a dataclass is a JAX pytree whether JAX is imported before or after it."""

import subprocess
import sys

SCRIPT = """
import sys
from dataclasses import dataclass, field
from omniretarget_jax.pytrees import pytree_dataclass

@pytree_dataclass
@dataclass(frozen=True)
class Before:
    value: object
    label: str = field(default="x", metadata={"static": True})

assert "jax" not in sys.modules
import jax
import jax.numpy as jnp

@pytree_dataclass
@dataclass(frozen=True)
class After:
    value: object

for tree in (Before(jnp.ones(2), "y"), After(jnp.ones(2))):
    leaves, treedef = jax.tree.flatten(tree)
    assert len(leaves) == 1 and leaves[0].shape == (2,), (tree, leaves)
    doubled = jax.jit(lambda t: jax.tree.map(lambda v: 2 * v, t))(tree)
    assert type(doubled) is type(tree) and float(doubled.value.sum()) == 4.0
assert jax.tree.map(lambda v: v, Before(1.0, "y")).label == "y"  # static: kept, not mapped
print("ok")
"""


def test_a_dataclass_defined_before_jax_is_imported_is_registered_when_it_is():
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-3000:]
