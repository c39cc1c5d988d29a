"""Exercise 01: the critic's energy and the InfoNCE loss (notebook ex01_infonce.ipynb).

TASK. The critic scores every (o_i, a_i) of a batch against every goal g_j at once, as the
energy matrix F[i, j] = f(o_i, a_i, g_j) = -||phi_i - psi_j||_2, where phi = phi(o, a) and
psi = psi(g) are representations of size d. Row i's true goal (the future it reached) is
goal i, so the positives sit on the diagonal. Write
  1. energy(phi, psi): the (B, K) matrix of negative L2 distances, without building a
     (B, K, d) tensor (expand |a - b|^2 = |a|^2 + |b|^2 - 2 a.b);
  2. infonce_loss(logits, kind, logsumexp_penalty): the contrastive loss of that matrix.
Both must run under jax.jit (no Python `if` on array values, no float(x)).

Conventions of the oracle (minicrl/icrl.py), which the grader compares you with:
  * energy adds 1e-6 under the square root: -sqrt(max(sq, 0) + 1e-6), so the gradient is
    finite where a distance is exactly 0.
  * forward  = -mean_i log softmax_j(F[i, :])[i]   (each row picks its goal)
    backward = -mean_i log softmax_j(F[:, i])[i]   (each column picks its (o, a))
    symmetric = forward + backward                  (the paper's Eq. 7)
  * the penalty is c * mean_i (logsumexp_j F[i, j])^2, over ROWS, added for every kind;
    c = logsumexp_penalty.
  * means over the batch, not sums.
Grade with:  make grade   (or: pytest tests/grading/test_ex01_infonce.py --impl workspace)
"""
import jax
import jax.numpy as jnp


def energy(phi, psi):
    """All pairs F[i, j] = -||phi_i - psi_j||_2. phi: (B, d), psi: (K, d) -> (B, K).

    phi and psi are arrays (the outputs of icrl.phi and icrl.psi), not functions.
    """
    raise NotImplementedError(
        "energy: write the (B, K) squared distances from the expansion |a|^2 + |b|^2 - 2 a.b, "
        "with the cross terms as one matrix product and never a (B, K, d) difference, then clamp "
        "them at 0 and return minus their square root as the docstring says. Hints: notebook "
        "ex01_infonce.ipynb, part 1")


def infonce_loss(logits, kind="symmetric", logsumexp_penalty=0.1):
    """Contrastive loss of an energy matrix. logits: (B, B), positives on the diagonal -> scalar ().

    kind: "forward", "backward" or "symmetric" (raise ValueError for anything else).
    Returns the loss of that kind + logsumexp_penalty * mean_i (logsumexp_j logits[i, j])^2.
    """
    raise NotImplementedError(
        "infonce_loss: read each row as classifying its goal among the batch's goals (forward) "
        "and each column as classifying its (o, a) among the batch's pairs (backward); the loss "
        "is minus the mean log-probability of the diagonal, plus the penalty on the rows' "
        "logsumexps. Hints: notebook ex01_infonce.ipynb, part 2")
