"""Exercise 01, answered: the critic's energy and the InfoNCE loss (the paper's Section 4, Eq. 7).

The critic scores every pair in a batch at once: row i of the energy matrix F holds how well
(o_i, a_i) matches each goal g_j, and the diagonal holds the true pairs (goal j = i is the
future that row i actually reached). InfoNCE turns each row into a B-way classification.
"""
import jax
import jax.numpy as jnp


def energy(phi, psi):
    """All pairs F[i, j] = -||phi_i - psi_j||_2. phi: (B, d), psi: (K, d) -> (B, K).

    phi and psi are the representations (arrays), e.g. the outputs of icrl.phi and icrl.psi.
    """
    # Expanding ||a - b||^2 = ||a||^2 + ||b||^2 - 2 a.b needs one (B, d) x (d, K) matrix
    # product, where phi[:, None] - psi[None] would build a (B, K, d) tensor first.
    phi_sq = jnp.sum(phi * phi, axis=1, keepdims=True)    # (B, 1)
    psi_sq = jnp.sum(psi * psi, axis=1, keepdims=True).T  # (1, K)
    squared = phi_sq + psi_sq - 2.0 * (phi @ psi.T)       # (B, K)
    # Rounding can push a squared distance of 0 slightly below 0; clamp it. The 1e-6 keeps
    # the square root's gradient finite where phi_i == psi_j.
    return -jnp.sqrt(jnp.clip(squared, 0.0, None) + 1e-6)


def infonce_loss(logits, kind="symmetric", logsumexp_penalty=0.1):
    """InfoNCE from an energy matrix logits = F: (B, B) -> scalar. Positives on the diagonal.

    kind "forward" (each row classifies goals), "backward" (each column classifies (o, a)
    pairs) or "symmetric" (their sum, the paper's Eq. 7); the penalty c * mean_i
    (logsumexp_j F[i, j])^2 is added for every kind.
    """
    if logits.ndim != 2 or logits.shape[0] != logits.shape[1]:
        raise ValueError(f"logits must be a square (B, B) matrix, got shape {logits.shape}")
    if kind not in ("forward", "backward", "symmetric"):
        raise ValueError(f"kind must be 'forward', 'backward' or 'symmetric', got {kind!r}")

    # Row i: "which goal in the batch is the future of (o_i, a_i)?"; the answer is goal i.
    forward = -jnp.mean(jnp.diagonal(jax.nn.log_softmax(logits, axis=1)))
    # Column j: "which (o, a) in the batch reached goal g_j?"; the answer is row j.
    backward = -jnp.mean(jnp.diagonal(jax.nn.log_softmax(logits, axis=0)))
    if kind == "forward":
        loss = forward
    elif kind == "backward":
        loss = backward
    else:
        loss = forward + backward

    # Softmax ignores a constant added to a row, so nothing in the classification pins the
    # scale of f; pulling each row's logsumexp towards 0 does (the paper's code, c = 0.1).
    row_logsumexp = jax.nn.logsumexp(logits, axis=1)      # (B,)
    return loss + logsumexp_penalty * jnp.mean(row_logsumexp**2)
