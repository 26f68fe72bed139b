// The report's copy buttons (the export snippets), inlined into report.html.
document.querySelectorAll('button.copy').forEach(function (b) {
  b.addEventListener('click', function () {
    var text = b.parentElement.nextElementSibling.textContent;
    var done = function () { b.textContent = 'copied'; setTimeout(function () { b.textContent = 'copy'; }, 1200); };
    if (navigator.clipboard) { navigator.clipboard.writeText(text).then(done); }
    else { var r = document.createRange(); r.selectNodeContents(b.parentElement.nextElementSibling);
           var s = window.getSelection(); s.removeAllRanges(); s.addRange(r); document.execCommand('copy'); done(); }
  });
});
