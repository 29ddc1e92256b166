"""The limit surface: limit stencils at vertices and exact evaluation at any (chart, u, v)."""

from ._masks import LimitOperator as LimitOperator
from ._masks import limit_masks as limit_masks
from ._masks import limit_operator as limit_operator
from ._evaluator import LimitEvaluator as LimitEvaluator
from ._evaluator import LimitFirstDerivatives as LimitFirstDerivatives
from ._evaluator import LimitSecondDerivatives as LimitSecondDerivatives
