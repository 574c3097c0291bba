"""The graph-based room simulator: scenes, state graph, renderer, visibility, episodes."""
