"""The walker listing's sequential interval estimation, as printed (for tests)."""

import numpy as np

Z = 1.2816


def listing_ie(returns: np.ndarray, budget: int, seed_formula: bool) -> list[int]:
    """The walker listing's sequential IE, as printed (MATLAB's max → first).

    ``returns[i]`` is what individual i scores in every episode. The default
    ranks by the mean plus z σ/√e over finished episodes; the quirk by the last
    return plus z std(e)/√e_i, std(e) being the spread of the episode counts.
    """
    p = len(returns)
    e = np.zeros(p)
    total, sq, last = np.zeros(p), np.zeros(p), np.zeros(p)
    order, index = [], -1
    for _ in range(budget):
        if e.min() == 0:
            index += 1
        else:
            if seed_formula:
                ucb = last + Z * np.std(e) / np.sqrt(e)
            else:
                mean = total / e
                ucb = mean + Z * np.sqrt(np.maximum(sq / e - mean**2, 0)) / np.sqrt(e)
            index = int(np.argmax(ucb))
        order.append(index)
        e[index] += 1
        r = returns[index]
        total[index] += r
        sq[index] += r * r
        last[index] = r
    return order
