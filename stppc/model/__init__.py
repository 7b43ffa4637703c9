"""The paper's equations as scalar compiled functions (graph, plant, leader, performance, auxiliary, observer, controller); imports nothing else of stppc."""

__all__ = ['auxiliary', 'controller', 'graph', 'leader', 'leader_family', 'observer', 'performance', 'plant']
