// Loaded on the pages with widgets, between require.js and the widget manager (embed-amd.js):
// see nb_ipywidgets_js in _config.yml.
(function () {
  var root = new URL((document.documentElement.dataset.content_root || "./") + "_static/",
                     document.baseURI).href;
  // The widget manager finds its own files (its Font Awesome fonts) from the URL of its module;
  // without this path that URL is beside the page, in @jupyter-widgets/html-manager/dist/.
  window.require.config({paths: {"@jupyter-widgets/html-manager/dist": root + "html-manager"}});
  // Its controls typeset their labels with MathJax 2's MathJax.Hub.Queue; the book has MathJax 3,
  // without MathJax.Hub (a TypeError while a widget renders). The widgets render at "load".
  document.addEventListener("DOMContentLoaded", function () {
    var mathjax = window.MathJax;
    if (mathjax && mathjax.version && mathjax.startup && !mathjax.Hub) {
      mathjax.Hub = {Queue: function (job) {
        mathjax.startup.promise.then(function () { return mathjax.typesetPromise([job[2]]); });
      }};
    }
  });
})();
