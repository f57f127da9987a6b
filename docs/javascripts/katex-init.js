// Render the formulas pymdownx.arithmatex marks (generic mode) with the KaTeX shipped in assets/katex:
// the site needs no network. document$ is Material's page-change observable (instant navigation).
document$.subscribe(({ body }) => {
  renderMathInElement(body, {
    delimiters: [
      { left: "\\[", right: "\\]", display: true },
      { left: "\\(", right: "\\)", display: false },
    ],
    throwOnError: false,
  });
});
